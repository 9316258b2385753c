"""Continuous (swept) collision detection over one time step, batched over environments.

Every body moves linearly over the step: its centre is ``p0 + s * disp`` for the step parameter
``s`` in [0, 1] (s = 0 at the start of the step, 1 at its end). For every mover we want the time
of impact (TOI): the earliest s at which it *touches* another body, i.e. the centre distance is
``<= ra + rb`` for a circle, or the distance from the centre to the segment is ``<= r`` for a
static wall. Because the answer is solved in closed form, nothing tunnels, however large the
displacement and however thin the obstacle.

Circle vs circle. With the relative position ``p = pa - pb`` and relative displacement
``v = da - db``, the bodies touch when ``|p + s v|^2 = R^2``, ``R = ra + rb``:
``A s^2 + 2 B s + C = 0`` with ``A = v.v``, ``B = p.v``, ``C = p.p - R^2``. ``C <= 0`` means
touching already (TOI 0); otherwise a contact needs ``B < 0`` (approaching) and
``B^2 - A C >= 0``, at the smaller root ``s = C / (-B + sqrt(B^2 - A C))`` (the cancellation-free
form of ``(-B - sqrt(.)) / A``), kept if ``s <= 1``. A grazing contact (discriminant 0) counts.

Moving circle vs static segment. The set of centres within ``r`` of a segment is a capsule:
the segment's two end disks of radius ``r`` plus the rectangle between the two lines offset by
``+-r``. The path (a straight line) first enters the capsule either through one of the long
sides (the centre's signed distance to the segment's line reaches ``+-r`` while its projection
lies inside the segment) or through an end disk (circle vs point, the quadratic above with
``R = r``); entering the rectangle through its short end is entering an end disk first. The TOI
is the earliest of these candidates. A zero-length segment is just a point. A segment farther
from the start than ``r`` plus the length of the step cannot be reached and is skipped after
the distance test (most walls and polygon edges, most steps). Polygon obstacles come in as their
edges, after the walls: the caller tells their hits apart by index.

The kernel is compiled with numba (``fastmath=False``) and takes the movers and the circular
bodies as named bundles (``Movers``, ``Bodies``; ``hamron.sim.bundle``); it runs as
serial/parallel twins (``hamron.sim.parallel``: the threshold and the cache policy).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from hamron.sim.bundle import bundle
from hamron.sim.parallel import Twins

__all__ = ["Bodies", "Movers", "circle_toi", "segment_toi", "swept_toi"]

_INF = math.inf


@bundle
class Movers(NamedTuple):
    """The bodies whose time of impact is wanted (float64 unless noted, C-contiguous)."""

    p0: np.ndarray  # [E, A, 2] centres at s = 0 (m)
    disp: np.ndarray  # [E, A, 2] displacement over the step (m)
    radius: np.ndarray  # [E, A] (m)
    valid: np.ndarray  # [E, A] bool: movers to check (others get inf / -1)
    self_circle: np.ndarray  # [A] int64 index in Bodies of mover a's own body (skipped), -1: none


@bundle
class Bodies(NamedTuple):
    """The circular bodies the movers can touch, all moving linearly over the step."""

    p0: np.ndarray  # [E, C, 2] centres at s = 0 (m)
    disp: np.ndarray  # [E, C, 2] displacement over the step (0 if static) (m)
    radius: np.ndarray  # [E, C] (m)
    valid: np.ndarray  # [E, C] bool, False entries are ignored


@njit(cache=True, nogil=True)
def circle_toi(px, py, vx, vy, rad):
    """Earliest s in [0, 1] with ``|(px, py) + s (vx, vy)| <= rad``, ``inf`` if none.

    ``(px, py)``: relative position at s = 0 (mover minus other body); ``(vx, vy)``: relative
    displacement over the step; ``rad``: sum of radii (m).
    """
    C = px * px + py * py - rad * rad
    if C <= 0.0:
        return 0.0
    B = px * vx + py * vy
    if B >= 0.0:
        return _INF  # not approaching (also covers no relative motion)
    A = vx * vx + vy * vy
    disc = B * B - A * C
    if disc < 0.0:
        return _INF
    s = C / (math.sqrt(disc) - B)
    return s if s <= 1.0 else _INF


@njit(cache=True, nogil=True)
def segment_toi(px, py, dx, dy, rad, x1, y1, x2, y2):
    """Earliest s in [0, 1] at which a circle of radius ``rad`` moving from ``(px, py)`` by
    ``(dx, dy)`` comes within ``rad`` of the static segment (x1, y1)-(x2, y2); ``inf`` if none."""
    sx = x2 - x1
    sy = y2 - y1
    qx = px - x1
    qy = py - y1
    L2 = sx * sx + sy * sy
    # already touching?
    lam = 0.0
    if L2 > 0.0:
        lam = (qx * sx + qy * sy) / L2
        lam = min(max(lam, 0.0), 1.0)
    cx = qx - lam * sx
    cy = qy - lam * sy
    d2 = cx * cx + cy * cy
    if d2 <= rad * rad:
        return 0.0
    # out of reach: the centre moves |d| over the step, so the segment must be within rad + |d|
    # (the factor keeps rounding from ever skipping a contact the tests below would find)
    reach = rad + math.sqrt(dx * dx + dy * dy)
    if d2 > reach * reach * (1.0 + 1e-9):
        return _INF
    # end disks
    best = circle_toi(qx, qy, dx, dy, rad)
    if L2 > 0.0:
        s2 = circle_toi(px - x2, py - y2, dx, dy, rad)
        if s2 < best:
            best = s2
        # long sides: signed distance to the line reaches +-rad
        L = math.sqrt(L2)
        nx = -sy / L
        ny = sx / L
        h0 = qx * nx + qy * ny
        hd = dx * nx + dy * ny
        if abs(h0) > rad and h0 * hd < 0.0:
            target = rad if h0 > 0.0 else -rad
            s = (target - h0) / hd  # > 0
            if s <= 1.0 and s < best:
                lam_s = ((qx + s * dx) * sx + (qy + s * dy) * sy) / L2
                if lam_s >= 0.0 and lam_s <= 1.0:
                    best = s
    return best


@njit(cache=True, nogil=True)
def _toi_env(e, movers, bodies, segments, toi_out, hit_out):
    """All movers of environment e; ``movers`` and ``bodies`` are plain tuples of the bundles
    (``hamron.sim.bundle``)."""
    movers = Movers(*movers)
    bodies = Bodies(*bodies)
    A = movers.p0.shape[1]
    C = bodies.p0.shape[1]
    W = segments.shape[1]
    for a in range(A):
        best = _INF
        hit = -1
        if movers.valid[e, a]:
            px = movers.p0[e, a, 0]
            py = movers.p0[e, a, 1]
            dx = movers.disp[e, a, 0]
            dy = movers.disp[e, a, 1]
            ra = movers.radius[e, a]
            me = movers.self_circle[a]
            for c in range(C):
                if c == me or not bodies.valid[e, c]:
                    continue
                s = circle_toi(px - bodies.p0[e, c, 0], py - bodies.p0[e, c, 1],
                               dx - bodies.disp[e, c, 0], dy - bodies.disp[e, c, 1],
                               ra + bodies.radius[e, c])
                if s < best:
                    best = s
                    hit = c
                    if s == 0.0:
                        break  # nothing can come earlier; ties go to the lowest index
            if best > 0.0:
                for w in range(W):
                    s = segment_toi(px, py, dx, dy, ra, segments[e, w, 0], segments[e, w, 1],
                                    segments[e, w, 2], segments[e, w, 3])
                    if s < best:
                        best = s
                        hit = C + w
                        if s == 0.0:
                            break
        toi_out[e, a] = best
        hit_out[e, a] = hit


@njit(cache=True)
def _toi_serial(movers, bodies, segments, toi_out, hit_out):
    for e in range(toi_out.shape[0]):
        _toi_env(e, movers, bodies, segments, toi_out, hit_out)


@njit(cache=True, parallel=True)
def _toi_parallel(movers, bodies, segments, toi_out, hit_out):
    for e in prange(toi_out.shape[0]):
        _toi_env(e, movers, bodies, segments, toi_out, hit_out)


TOI_TWINS = Twins(_toi_serial, _toi_parallel)


def swept_toi(movers: Movers, bodies: Bodies, segments: np.ndarray, toi_out: np.ndarray,
              hit_out: np.ndarray) -> None:
    """Time of first contact over one step for every mover; writes ``toi_out``, ``hit_out``.

    Args:
        movers: the moving bodies (``Movers``), A per environment.
        bodies: the circular bodies (``Bodies``), C per environment; a mover's own body among
            them is skipped through ``movers.self_circle``.
        segments: ``[E, W, 4]`` float64, static walls (x1, y1, x2, y2) (m).
        toi_out: ``[E, A]`` float64, earliest s in [0, 1] of contact; 0 if touching at s = 0;
            ``inf`` if no contact during the step.
        hit_out: ``[E, A]`` int64, the body touched first: c in [0, C) for a circle, C + w for
            segment w, -1 for none. Ties go to the lowest index (circles before segments).

    All arrays must be C-contiguous with these dtypes.
    """
    TOI_TWINS.pick(toi_out.shape[0])(tuple(movers), tuple(bodies), segments, toi_out, hit_out)
