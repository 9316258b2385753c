"""2D LiDAR: exact ray casts against circles and segments, batched over environments.

Every robot r of environment e casts ``n`` rays from its centre; ray k points along the world
angle ``yaw[e, r] + ray_angles[k]``. A ray returns the distance to its first intersection with
a valid circle (other than the robot's own body) or a segment, clipped to ``max_range``.

Algorithm (per robot, all in one compiled loop, ``prange`` over environments):

1. Ray directions. ``cos``/``sin`` of the ray angles are computed once per call; a robot's world
   directions follow by rotating them by its yaw (4 multiplies a ray, no trigonometry).
2. Inside test. If the origin lies inside or on a valid non-self circle
   (``|o - c|^2 - r^2 <= 0``) every ray of that robot returns 0.
3. Circles. A circle at distance ``d > r`` can only be hit by rays within ``asin(r/d)`` of its
   bearing, and only if ``d - r < max_range``. That angular window is turned into index ranges of
   rays, with one ray of margin each side so that the culling is always a superset of the true
   hits (the bearing comes from a polynomial atan2, good to 3.8e-8 rad, and the window is widened
   by 1e-7 rad besides; culling decides only which rays are tested, never a range). Where the
   window runs past either end of the ray span it is also tried shifted by -+2pi, so bearings
   across the +-pi wrap, and a 360 deg field of view, are covered. Each ray in the window solves
   the quadratic
   ``t^2 + 2 b t + c = 0`` with ``b = (o - centre) . u``, ``c = |o - centre|^2 - r^2``: a hit iff
   ``b < 0`` and ``b^2 - c >= 0`` (a tangent ray hits at the tangent point), at
   ``t = c / (-b + sqrt(b^2 - c))`` (the cancellation-free form of ``-b - sqrt(b^2 - c)``).
4. Segments. The part of a segment within ``max_range`` of the origin is found by clipping the
   segment with the range disk (a quadratic in the segment parameter); a segment with no such
   part is skipped. The angular span of that part, seen from the origin, gives the ray window as
   for circles (not culled when the origin lies within 1e-9 m of the segment's line, or sees the
   segment across nearly 180 deg). A ray ``o + t u`` meets segment ``p1 + v (p2 - p1)`` where
   ``t = (q x s) / (u x s)``,
   ``v = (q x u) / (u x s)`` with ``q = p1 - o``, ``s = p2 - p1`` (2D cross products); a hit iff
   ``t >= 0`` and ``0 <= v <= 1``. **A ray parallel to a segment never hits it**: parallel means
   ``|u x s| <= 1e-12 |s|`` (within about 1e-12 rad), where the two cross products are rounding
   noise; this includes zero-length segments. A segment seen edge-on is a zero-area target, and
   wall end points are in practice shared with another wall that the ray does hit.
5. Polygon obstacles are their edges, segments from ``two_sided`` on, each polygon's listed
   counter-clockwise (interior on the left). From outside a polygon a ray enters it through an
   edge whose outer side faces the origin, so an edge whose line has the origin on its inner
   side (or on the line) is skipped before any other work: about half of every polygon's edges.
   The ranges are those of casting at every edge, as long as the origin is outside every
   polygon (spawning and the swept collisions keep robots out; a caster inside a polygon would
   see through it, where inside a circle every ray returns 0).

Culling is used when the ray angles are evenly spaced, increasing and span at most 2pi (as
``observation.lidar_angles`` makes them); otherwise every ray is tested against every object,
with the same results. Arithmetic is plain IEEE float64 (``fastmath=False``).

The kernel takes three named bundles (``LidarRobots``, ``LidarWorld``, ``LidarParams``;
``hamron.sim.bundle``) and runs as serial/parallel twins (``hamron.sim.parallel``: the
threshold and the cache policy). On a machine whose cores are busy with other processes, set
``OMP_WAIT_POLICY=PASSIVE`` before the first parallel call (``docs/performance.md`` has the
measurements).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from hamron.sim.bundle import bundle
from hamron.sim.parallel import Twins

__all__ = ["LidarParams", "LidarRobots", "LidarWorld", "lidar_points", "lidar_scan"]

_TWO_PI = 2.0 * math.pi
_LINE_EPS = 1e-9  # m: an origin this close to a segment's line disables that segment's culling
_PARALLEL_SIN = 1e-12  # a ray within this sine of a segment's direction counts as parallel


@bundle
class LidarRobots(NamedTuple):
    """The robots that cast rays (float64 and int64 arrays, C-contiguous)."""

    origin: np.ndarray  # [E, R, 2] ray origins (robot centres), world frame (m)
    yaw: np.ndarray  # [E, R] headings (rad)
    self_circle: np.ndarray  # [R] int64 index in C of robot r's own body (its rays ignore it), -1: none


@bundle
class LidarWorld(NamedTuple):
    """What the rays can hit."""

    circles: np.ndarray  # [E, C, 3] (x, y, radius) of every circular body (m)
    circle_valid: np.ndarray  # [E, C] bool, False entries are ignored
    segments: np.ndarray  # [E, W, 4] walls, then polygon edges (x1, y1, x2, y2) (m)
    two_sided: int  # segments [0, two_sided) are walls; the rest are counter-clockwise polygon edges


@bundle
class LidarParams(NamedTuple):
    """The sensor: ray angles and range."""

    ray_angles: np.ndarray  # [n] float64 ray angles relative to the yaw (rad)
    max_range: float  # range of a ray that hits nothing (m)


@njit(cache=True, nogil=True)
def _ray_setup(params):
    """Unit directions of the ray angles of ``params`` (a plain ``LidarParams``) and the
    culling parameters.

    Returns the tuple ``rays = (ca [n], sa [n], a0, step, centre, cull)`` that ``_scan_env``
    unpacks: ray k at ``a0 + k * step`` when ``cull``; ``centre`` is the middle of the ray span.
    A plain tuple, not a named one: a named tuple built inside a kernel cannot enter a
    ``prange`` body (``hamron.sim.bundle``).
    """
    ray_angles = LidarParams(*params).ray_angles
    n = ray_angles.shape[0]
    ca = np.empty(n)  # [n]
    sa = np.empty(n)  # [n]
    for k in range(n):
        ca[k] = math.cos(ray_angles[k])
        sa[k] = math.sin(ray_angles[k])
    a0 = ray_angles[0] if n > 0 else 0.0
    step = 0.0
    cull = False
    if n >= 2:
        step = (ray_angles[n - 1] - a0) / (n - 1)
        span = ray_angles[n - 1] - a0
        cull = step > 0.0 and span <= _TWO_PI * (1.0 + 1e-12)
        if cull:
            tol = 1e-9 * step
            for k in range(n):
                if abs(ray_angles[k] - (a0 + k * step)) > tol:
                    cull = False
                    break
    centre = a0 + 0.5 * step * (n - 1) if n >= 2 else a0
    return ca, sa, a0, step, centre, cull


# atan(a) on [0, 1] as an odd polynomial (Abramowitz & Stegun 4.4.49): |error| < 3.8e-8 rad
_ATAN_C = (0.9999993329, -0.3332985605, 0.1994653599, -0.1390853351, 0.0964200441,
           -0.0559098861, 0.0218612288, -0.0040540580)
_ATAN_ERR = 1e-7  # rad, added to every culling window: > the approximation's error


@njit(cache=True, nogil=True, inline="always")
def _approx_atan2(y, x):
    """atan2(y, x) to within 3.8e-8 rad (mod 2pi), for the culling windows only, never a range."""
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    if hi == 0.0:
        return 0.0
    a = min(ax, ay) / hi
    s = a * a
    c = _ATAN_C
    r = a * (c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * (c[5] + s * (
        c[6] + s * c[7])))))))
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    return -r if y < 0.0 else r


@njit(cache=True, nogil=True, inline="always")
def _wrap(x):
    """x wrapped into [-pi, pi)."""
    return x - _TWO_PI * math.floor((x + math.pi) / _TWO_PI)


@njit(cache=True, nogil=True, inline="always")
def _window(lo_ang, hi_ang, a0, inv_step, n):
    """Indices [k0, k1] (inclusive, k0 > k1 if empty) of the rays in [lo_ang, hi_ang], plus one
    ray of margin each side."""
    f0 = (lo_ang - a0) * inv_step
    f1 = (hi_ang - a0) * inv_step
    if f1 < -1.0 or f0 > n:
        return 1, 0
    # clamped before the int conversion, which overflows for a tiny ray step (the indices after
    # the clamp below are the same)
    f0 = max(f0, -1.0)
    f1 = min(f1, float(n))
    k0 = int(math.ceil(f0)) - 1
    k1 = int(math.floor(f1)) + 1
    if k0 < 0:
        k0 = 0
    if k1 > n - 1:
        k1 = n - 1
    return k0, k1


@njit(cache=True, nogil=True, inline="always")
def _circle_rays(out_row, dx, dy, fx, fy, c, k0, k1):
    """Cast rays k0..k1 at one circle; f = origin - centre, c = |f|^2 - r^2 > 0."""
    for k in range(k0, k1 + 1):
        b = fx * dx[k] + fy * dy[k]
        if b < 0.0:
            disc = b * b - c
            if disc >= 0.0:
                t = c / (math.sqrt(disc) - b)
                if t < out_row[k]:
                    out_row[k] = t


@njit(cache=True, nogil=True, inline="always")
def _segment_rays(out_row, dx, dy, qx, qy, sx, sy, tiny, k0, k1):
    """Cast rays k0..k1 at one segment; q = p1 - origin, s = p2 - p1; |u x s| <= tiny: parallel."""
    qs = qx * sy - qy * sx  # q x s
    for k in range(k0, k1 + 1):
        denom = dx[k] * sy - dy[k] * sx  # u x s
        if abs(denom) > tiny:
            t = qs / denom
            if t >= 0.0 and t < out_row[k]:
                v = (qx * dy[k] - qy * dx[k]) / denom  # (q x u) / (u x s)
                if v >= 0.0 and v <= 1.0:
                    out_row[k] = t


@njit(cache=True, nogil=True)
def _scan_env(e, robots, world, params, rays, out):
    """All rays of all robots of environment e, written into out[e]. ``robots``, ``world`` and
    ``params`` are plain tuples of the bundles (``hamron.sim.bundle``)."""
    robots = LidarRobots(*robots)
    world = LidarWorld(*world)
    max_range = LidarParams(*params).max_range
    origin, yaw, self_circle = robots.origin, robots.yaw, robots.self_circle
    circles, circle_valid, segments, two_sided = world.circles, world.circle_valid, world.segments, world.two_sided
    ca, sa, a0, step, centre, cull = rays  # from _ray_setup
    R = origin.shape[1]
    C = circles.shape[1]
    W = segments.shape[1]
    n = ca.shape[0]
    dx = np.empty(n)  # [n] world ray directions of the current robot
    dy = np.empty(n)  # [n]
    inv_step = 1.0 / step if cull else 0.0
    first = a0 - step  # first ray, less the margin
    last = a0 + n * step  # last ray, plus the margin
    for r in range(R):
        row = out[e, r]  # [n]
        ox = origin[e, r, 0]
        oy = origin[e, r, 1]
        me = self_circle[r]

        # 2. origin inside a circle -> all zeros
        inside = False
        for c_i in range(C):
            if c_i == me or not circle_valid[e, c_i]:
                continue
            fx = ox - circles[e, c_i, 0]
            fy = oy - circles[e, c_i, 1]
            rad = circles[e, c_i, 2]
            if fx * fx + fy * fy - rad * rad <= 0.0:
                inside = True
                break
        if inside:
            for k in range(n):
                row[k] = 0.0
            continue

        for k in range(n):
            row[k] = max_range
        # 1. world directions
        yw = yaw[e, r]
        cy = math.cos(yw)
        sy = math.sin(yw)
        for k in range(n):
            dx[k] = cy * ca[k] - sy * sa[k]
            dy[k] = sy * ca[k] + cy * sa[k]

        # 3. circles
        for c_i in range(C):
            if c_i == me or not circle_valid[e, c_i]:
                continue
            fx = ox - circles[e, c_i, 0]
            fy = oy - circles[e, c_i, 1]
            rad = abs(circles[e, c_i, 2])
            d2 = fx * fx + fy * fy
            c = d2 - rad * rad
            d = math.sqrt(d2)
            if d - rad >= max_range:
                continue
            if not cull:
                _circle_rays(row, dx, dy, fx, fy, c, 0, n - 1)
                continue
            half = math.asin(min(rad / d, 1.0)) + _ATAN_ERR
            bearing = _approx_atan2(-fy, -fx) - yw
            mid = centre + _wrap(bearing - centre)
            lo = mid - half
            hi = mid + half
            for m in range(-1, 2):  # the window, and its images across the wrap when needed
                if (m == 1 and lo >= first) or (m == -1 and hi <= last):
                    continue
                k0, k1 = _window(lo + m * _TWO_PI, hi + m * _TWO_PI, a0, inv_step, n)
                if k0 <= k1:
                    _circle_rays(row, dx, dy, fx, fy, c, k0, k1)

        # 4. segments
        for w in range(W):
            p1x = segments[e, w, 0]
            p1y = segments[e, w, 1]
            sx = segments[e, w, 2] - p1x
            sy_ = segments[e, w, 3] - p1y
            qx = p1x - ox
            qy = p1y - oy
            if w >= two_sided and qx * sy_ - qy * sx >= 0.0:
                continue  # 5. a polygon edge seen from its inner side
            # clip to the range disk: |q + v s|^2 <= max_range^2, v in [0, 1]
            A = sx * sx + sy_ * sy_  # |s|^2
            if A == 0.0:
                continue  # zero length: parallel to every ray, never hit
            B = qx * sx + qy * sy_
            Cq = qx * qx + qy * qy - max_range * max_range
            disc = B * B - A * Cq
            if disc < 0.0:
                continue
            sq = math.sqrt(disc)
            v0 = max((-B - sq) / A, 0.0)
            v1 = min((-B + sq) / A, 1.0)
            if v0 > v1:
                continue
            tiny = _PARALLEL_SIN * math.sqrt(A)
            if not cull:
                _segment_rays(row, dx, dy, qx, qy, sx, sy_, tiny, 0, n - 1)
                continue
            # distance from origin to the segment's line
            if abs(qx * sy_ - qy * sx) <= _LINE_EPS * math.sqrt(A):
                _segment_rays(row, dx, dy, qx, qy, sx, sy_, tiny, 0, n - 1)
                continue
            b0 = _approx_atan2(qy + v0 * sy_, qx + v0 * sx) - yw
            b1 = _approx_atan2(qy + v1 * sy_, qx + v1 * sx) - yw
            delta = _wrap(b1 - b0)  # span < pi seen from off the line
            if abs(delta) > math.pi - 1e-6:  # too close to pi to trust which side: no culling
                _segment_rays(row, dx, dy, qx, qy, sx, sy_, tiny, 0, n - 1)
                continue
            mid = centre + _wrap(b0 + 0.5 * delta - centre)
            half = 0.5 * abs(delta) + _ATAN_ERR
            lo = mid - half
            hi = mid + half
            for m in range(-1, 2):  # the window, and its images across the wrap when needed
                if (m == 1 and lo >= first) or (m == -1 and hi <= last):
                    continue
                k0, k1 = _window(lo + m * _TWO_PI, hi + m * _TWO_PI, a0, inv_step, n)
                if k0 <= k1:
                    _segment_rays(row, dx, dy, qx, qy, sx, sy_, tiny, k0, k1)


@njit(cache=True)
def _scan_serial(robots, world, params, out):
    rays = _ray_setup(params)
    for e in range(out.shape[0]):
        _scan_env(e, robots, world, params, rays, out)


@njit(cache=True, parallel=True)
def _scan_parallel(robots, world, params, out):
    rays = _ray_setup(params)
    for e in prange(out.shape[0]):
        _scan_env(e, robots, world, params, rays, out)


SCAN_TWINS = Twins(_scan_serial, _scan_parallel)


def lidar_scan(robots: LidarRobots, world: LidarWorld, params: LidarParams, out: np.ndarray) -> None:
    """Cast every robot's LiDAR rays; writes ranges (m) into ``out`` in place.

    ``out`` ``[E, R, n]`` float64 is written fully: distances in [0, max_range]; 0 for every ray
    of a robot whose centre is inside (or on) a non-self circle. All arrays must be C-contiguous
    with the dtypes of the bundles' fields, and ``max_range`` a float (numba compiles one version
    per type).
    """
    SCAN_TWINS.pick(out.shape[0])(tuple(robots), tuple(world), tuple(params), out)


def lidar_points(origin, yaw, ranges, ray_angles) -> np.ndarray:
    """World-frame end points of the rays, for drawing.

    Args:
        origin: ``[..., 2]`` ray origins (m); yaw: ``[...]`` (rad); ranges: ``[..., n]`` (m);
        ray_angles: ``[n]`` (rad, relative to the yaw).

    Returns:
        ``[..., n, 2]`` float64 points ``origin + range * (cos, sin)(yaw + angle)``.
    """
    origin = np.asarray(origin, dtype=np.float64)
    ang = np.asarray(yaw, dtype=np.float64)[..., None] + np.asarray(ray_angles)  # [..., n]
    ranges = np.asarray(ranges, dtype=np.float64)  # [..., n]
    pts = np.empty((*ranges.shape, 2))  # [..., n, 2]
    pts[..., 0] = origin[..., None, 0] + ranges * np.cos(ang)
    pts[..., 1] = origin[..., None, 1] + ranges * np.sin(ang)
    return pts
