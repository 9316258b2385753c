"""Swept collision kernel vs a slow, obvious reference.

The reference does not reuse the kernel's closed forms: per pair it takes the distance function
g(s) = dist(mover(s), body(s)) - (sum of radii), which is convex in s (distance from a point
moving on a line to a point or a segment), finds its minimum on [0, 1] by ternary search and the
first root before it by bisection, in plain Python.

Touching is a boundary: near a grazing contact the time of impact is ill-conditioned, so the
reference gives a bracket per mover: ``lo`` with every radius grown by 1e-9 m, ``hi`` with every
radius shrunk by 1e-9 m (a bigger body touches earlier). The kernel must lie in
[lo - 1e-6, hi + 1e-6]; for an ordinary contact lo and hi agree to far better than 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hamron.sim.collision import Bodies, Movers, circle_toi, segment_toi, swept_toi
from hamron.sim.parallel import PARALLEL_MIN_ENVS

TOL = 1e-6
GROW = 1e-9  # m


# ----------------------------------------------------------------------------- reference


def _point_segment_distance(px, py, x1, y1, x2, y2):
    sx, sy = x2 - x1, y2 - y1
    L2 = sx * sx + sy * sy
    lam = 0.0 if L2 == 0 else min(max(((px - x1) * sx + (py - y1) * sy) / L2, 0.0), 1.0)
    return math.hypot(px - x1 - lam * sx, py - y1 - lam * sy)


def _circle_distance(px, py, dx, dy, qx, qy, ex, ey):
    """s -> centre distance of a mover (p + s d) and a moving circle (q + s e)."""
    return lambda s: math.hypot(px + s * dx - qx - s * ex, py + s * dy - qy - s * ey)


def _segment_distance(px, py, dx, dy, x1, y1, x2, y2):
    """s -> distance of a mover's centre (p + s d) to a static segment."""
    return lambda s: _point_segment_distance(px + s * dx, py + s * dy, x1, y1, x2, y2)


def _argmin_convex(f):
    """Minimiser of a convex function on [0, 1] (ternary search, to ~1e-17)."""
    a, b = 0.0, 1.0
    for _ in range(100):
        m1 = a + (b - a) / 3
        m2 = b - (b - a) / 3
        if f(m1) <= f(m2):
            b = m2
        else:
            a = m1
    s = 0.5 * (a + b)
    return min((s, 0.0, 1.0), key=f)


def ref_pair_toi(dist, s_min, rad):
    """First s in [0, 1] with dist(s) <= rad, given the minimiser s_min of the convex dist."""
    if dist(0.0) <= rad:
        return 0.0
    if dist(s_min) > rad:
        return math.inf
    a, b = 0.0, s_min  # dist(a) > rad >= dist(b); dist is non-increasing on [0, s_min]
    for _ in range(200):
        m = 0.5 * (a + b)
        if m in (a, b):
            break
        if dist(m) <= rad:
            b = m
        else:
            a = m
    return b


def ref_swept(p0, disp, radius, valid, circ_p0, circ_disp, circ_r, circ_valid, self_circle,
              segments):
    """lo [E, A], hi [E, A] brackets and pair [E, A, C + W, 2] (lo, hi) per body."""
    E, A = radius.shape
    C = circ_r.shape[1]
    W = segments.shape[1]
    pair = np.full((E, A, C + W, 2), np.inf)
    for e in range(E):
        for a in range(A):
            if not valid[e, a]:
                continue
            px, py = p0[e, a]
            dx, dy = disp[e, a]
            ra = radius[e, a]
            for c in range(C):
                if c == self_circle[a] or not circ_valid[e, c]:
                    continue
                dist = _circle_distance(px, py, dx, dy, *circ_p0[e, c], *circ_disp[e, c])
                s_min = _argmin_convex(dist)
                R = ra + circ_r[e, c]
                pair[e, a, c] = (ref_pair_toi(dist, s_min, R + GROW),
                                 ref_pair_toi(dist, s_min, R - GROW))
            for w in range(W):
                dist = _segment_distance(px, py, dx, dy, *segments[e, w])
                s_min = _argmin_convex(dist)
                pair[e, a, C + w] = (ref_pair_toi(dist, s_min, ra + GROW),
                                     ref_pair_toi(dist, s_min, ra - GROW))
    lo = pair[..., 0].min(-1) if C + W else np.full((E, A), np.inf)
    hi = pair[..., 1].min(-1) if C + W else np.full((E, A), np.inf)
    return lo, hi, pair


def run_swept(p0, disp, radius, valid, circ_p0, circ_disp, circ_r, circ_valid, self_circle,
              segments):
    E, A = np.shape(radius)
    toi = np.full((E, A), np.nan)
    hit = np.full((E, A), -7, np.int64)
    f64 = np.float64
    movers = Movers(p0=np.ascontiguousarray(p0, f64).reshape(E, A, 2),
                    disp=np.ascontiguousarray(disp, f64).reshape(E, A, 2),
                    radius=np.ascontiguousarray(radius, f64),
                    valid=np.ascontiguousarray(valid, np.bool_),
                    self_circle=np.ascontiguousarray(self_circle, np.int64))
    bodies = Bodies(p0=np.ascontiguousarray(circ_p0, f64).reshape(E, -1, 2),
                    disp=np.ascontiguousarray(circ_disp, f64).reshape(E, -1, 2),
                    radius=np.ascontiguousarray(circ_r, f64).reshape(E, -1),
                    valid=np.ascontiguousarray(circ_valid, np.bool_).reshape(E, -1))
    swept_toi(movers, bodies, np.ascontiguousarray(segments, f64).reshape(E, -1, 4), toi, hit)
    return toi, hit


def check_against_reference(*scene):
    toi, hit = run_swept(*scene)
    lo, hi, pair = ref_swept(*scene)
    E, A = toi.shape
    C = np.shape(scene[6])[1]
    W = np.shape(scene[9])[1]
    for e in range(E):
        for a in range(A):
            where = f"mover ({e}, {a}): kernel toi {toi[e, a]!r} hit {hit[e, a]}, reference " \
                    f"[{lo[e, a]!r}, {hi[e, a]!r}]"
            t = toi[e, a]
            assert lo[e, a] - TOL <= t <= hi[e, a] + TOL, where
            if math.isinf(t):
                assert hit[e, a] == -1, where
                continue
            assert 0.0 <= t <= 1.0, where
            h = hit[e, a]
            assert 0 <= h < C + W, where
            # the body it names is touched at that time
            assert pair[e, a, h, 0] - TOL <= t <= pair[e, a, h, 1] + TOL, where
    return toi, hit, lo, hi


# ----------------------------------------------------------------------------- random scenes


mostly_true = st.sampled_from([True, True, True, False])


@st.composite
def scenes(draw):
    E = draw(st.integers(1, 2))
    A = draw(st.integers(1, 3))
    C = draw(st.integers(0, 5))
    W = draw(st.integers(0, 3))

    def arr(shape, elements):
        size = int(np.prod(shape))
        return np.array(draw(st.lists(elements, min_size=size, max_size=size))).reshape(shape)

    def vectors(shape, speed):  # [*shape, 2] displacements, length drawn from `speed`
        length = arr(shape, speed)
        ang = arr(shape, st.floats(-math.pi, math.pi))
        return np.stack([length * np.cos(ang), length * np.sin(ang)], -1)

    p0 = arr((E, A, 2), st.floats(-5.0, 5.0))
    disp = vectors((E, A), st.sampled_from([0.25, 1.0, 6.0, 0.0]) | st.floats(0.0, 6.0))
    radius = arr((E, A), st.floats(0.01, 0.6))
    valid = arr((E, A), mostly_true).astype(bool)
    circ_p0 = arr((E, C, 2), st.floats(-6.0, 6.0))
    circ_disp = vectors((E, C), st.sampled_from([0.0, 0.3]) | st.floats(0.0, 2.0))
    circ_r = arr((E, C), st.floats(0.0, 0.8))
    circ_valid = arr((E, C), mostly_true).astype(bool)
    segments = arr((E, W, 4), st.floats(-6.0, 6.0))
    # put bodies on a mover's path: at path fraction u, offset sideways by k * (sum of radii)
    k_side = st.sampled_from([0.0, 0.5, 0.99, 1.0, 1.01, 2.0]) | st.floats(0.0, 2.0)
    for e in range(E):
        for c in range(C):
            if draw(mostly_true):
                a = draw(st.integers(0, A - 1))
                u = draw(st.floats(0.0, 1.2))
                k = draw(k_side)
                d = disp[e, a] - circ_disp[e, c]
                nrm = np.array([-d[1], d[0]]) / (np.hypot(*d) or 1.0)
                circ_p0[e, c] = p0[e, a] + u * d + k * (radius[e, a] + circ_r[e, c]) * nrm
        for w in range(W):
            mode = draw(st.sampled_from(["across", "end", "free"]))
            if mode == "free":
                continue
            a = draw(st.integers(0, A - 1))
            u = draw(st.floats(0.0, 1.2))
            length = draw(st.floats(0.0, 4.0))
            ang = draw(st.floats(-math.pi, math.pi))
            t = length * np.array([math.cos(ang), math.sin(ang)])
            m = p0[e, a] + u * disp[e, a]
            if mode == "across":  # a wall through a point of the path, at any angle
                segments[e, w] = (*(m - t / 2), *(m + t / 2))
            else:  # a wall whose end (first or second) lies near the path
                d = disp[e, a]
                nrm = np.array([-d[1], d[0]]) / (np.hypot(*d) or 1.0)
                end = m + draw(k_side) * radius[e, a] * nrm
                segments[e, w] = (*end, *(end + t)) if draw(st.booleans()) else (*(end + t), *end)
    # the movers' own bodies go last, as the simulator concatenates them
    circ_p0 = np.concatenate([circ_p0, p0], 1)
    circ_disp = np.concatenate([circ_disp, disp], 1)
    circ_r = np.concatenate([circ_r, radius], 1)
    circ_valid = np.concatenate([circ_valid, valid], 1)
    own = draw(st.lists(mostly_true, min_size=A, max_size=A))
    self_circle = np.array([C + a if own[a] else -1 for a in range(A)], dtype=np.int64)
    return p0, disp, radius, valid, circ_p0, circ_disp, circ_r, circ_valid, self_circle, segments


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_matches_reference_on_random_scenes(scene):
    check_against_reference(*scene)


def test_reference_bracket_is_tight_on_ordinary_scenes():
    """On random crowded scenes the bracket is tight (to 1e-6) for almost every mover, many
    movers collide, and the kernel equals the reference there."""
    rng = np.random.default_rng(3)
    E, A, C, W = 4, 6, 12, 4
    p0 = rng.uniform(-5, 5, (E, A, 2))
    disp = rng.normal(0, 1.5, (E, A, 2))
    radius = rng.uniform(0.1, 0.3, (E, A))
    circ_p0 = rng.uniform(-6, 6, (E, C, 2))
    circ_disp = rng.normal(0, 0.5, (E, C, 2)) * (rng.random((E, C, 1)) < 0.5)
    circ_r = rng.uniform(0.05, 0.5, (E, C))
    segments = rng.uniform(-6, 6, (E, W, 4))
    scene = (p0, disp, radius, np.ones((E, A), bool), circ_p0, circ_disp, circ_r,
             np.ones((E, C), bool), np.full(A, -1, np.int64), segments)
    toi, hit, lo, hi = check_against_reference(*scene)
    finite = np.isfinite(hi)
    tight = (lo == hi) | (np.abs(np.where(finite, hi, 0.0) - lo) < TOL)
    assert tight.mean() > 0.95
    assert 0.2 < np.isfinite(toi).mean() < 0.9
    assert (toi > 0).sum() > 5 and (hit >= C).sum() > 2  # contacts during the step, walls too
    np.testing.assert_allclose(toi[finite & tight], hi[finite & tight], atol=TOL, rtol=0)


# ----------------------------------------------------------------------------- golden cases


def one(p0, disp, radius=0.3, circles=(), segments=(), self_idx=-1, valid=True,
        circ_valid=None):
    """One mover in one environment; circles are (x, y, r) or (x, y, r, dx, dy)."""
    circ = np.array([tuple(c) + (0.0, 0.0) * (len(c) == 3) for c in circles],
                    dtype=np.float64).reshape(-1, 5)
    C = len(circ)
    cv = np.ones(C, bool) if circ_valid is None else np.array(circ_valid, bool)
    toi, hit = run_swept(np.array(p0, float).reshape(1, 1, 2), np.array(disp, float),
                         np.array([[radius]]), np.array([[valid]]), circ[:, :2].reshape(1, C, 2),
                         circ[:, 3:].reshape(1, C, 2), circ[:, 2].reshape(1, C),
                         cv.reshape(1, C), np.array([self_idx]),
                         np.array(segments, float).reshape(1, -1, 4))
    return toi[0, 0], hit[0, 0]


def test_robot_driven_at_wall_collides_when_gap_closes():
    wall = (2.0, -6.0, 2.0, 6.0)
    # centre at x = 1.5 moves 0.25 m towards the wall: touches when x = 1.7 (gap 0.2 closed)
    toi, hit = one((1.5, 0.0), (0.25, 0.0), segments=[wall])
    assert hit == 0 and toi == pytest.approx(0.8, abs=1e-12)
    # obliquely: the normal component closes the gap
    toi, hit = one((1.5, 0.0), (0.25, 0.25), segments=[wall])
    assert hit == 0 and toi == pytest.approx(0.8, abs=1e-12)
    # stopping short: no contact
    assert one((1.5, 0.0), (0.15, 0.0), segments=[wall]) == (math.inf, -1)
    # moving away
    assert one((1.5, 0.0), (-0.25, 0.0), segments=[wall]) == (math.inf, -1)


def test_no_tunnelling_through_thin_wall_or_tiny_obstacle():
    # a 0.02 m thick wall as a closed rectangle of four segments, crossed in one 5 m step
    x0, x1 = 2.0, 2.02
    box = [(x0, -3, x1, -3), (x1, -3, x1, 3), (x1, 3, x0, 3), (x0, 3, x0, -3)]
    toi, hit = one((0.0, 0.0), (5.0, 0.0), segments=box)
    assert hit == 3 and toi == pytest.approx((2.0 - 0.3) / 5.0, abs=1e-12)
    # a single wall segment
    toi, hit = one((0.0, 0.0), (5.0, 0.0), segments=[(2.0, -1.0, 2.0, 1.0)])
    assert hit == 0 and toi == pytest.approx(1.7 / 5.0, abs=1e-12)
    # a 0.05 m obstacle on the path, and one just off it
    toi, hit = one((0.0, 0.0), (5.0, 0.0), circles=[(2.5, 0.1, 0.025)])
    gap = math.sqrt(0.325**2 - 0.1**2)
    assert hit == 0 and toi == pytest.approx((2.5 - gap) / 5.0, abs=1e-12)
    assert one((0.0, 0.0), (5.0, 0.0), circles=[(2.5, 0.33, 0.025)]) == (math.inf, -1)
    # a wall end hit by the body's side, not its centre line
    for wall in [(2.0, 0.2, 2.0, 3.0), (2.0, 3.0, 2.0, 0.2)]:  # either end
        toi, hit = one((0.0, 0.0), (5.0, 0.0), segments=[wall])
        assert hit == 0 and toi == pytest.approx((2.0 - math.sqrt(0.09 - 0.04)) / 5.0, abs=1e-12)
    # the segment's end straight ahead, the wall pointing away along the path
    for wall in [(3.0, 0.0, 6.0, 0.0), (6.0, 0.0, 3.0, 0.0)]:
        toi, hit = one((0.0, 0.0), (5.0, 0.0), segments=[wall])
        assert hit == 0 and toi == pytest.approx(2.7 / 5.0, abs=1e-12)


def test_two_circles_head_on():
    # both 0.3 m, 2 m apart, each moving 1 m towards the other: touch when the gap 1.4 closes
    toi, hit = one((0.0, 0.0), (1.0, 0.0), circles=[(2.0, 0.0, 0.3, -1.0, 0.0)])
    assert hit == 0 and toi == pytest.approx(0.7, abs=1e-12)
    # a moving human catching up with a slower robot from behind
    toi, hit = one((0.0, 0.0), (0.2, 0.0), circles=[(-1.0, 0.0, 0.3, 0.8, 0.0)])
    assert hit == 0 and toi == pytest.approx(0.4 / 0.6, abs=1e-12)


def test_contact_late_in_the_step_and_at_its_end():
    # radii 0.25 + 0.25, gap 1.5: a 1.6 m step touches at s = 1.5 / 1.6
    toi, hit = one((0.0, 0.0), (1.6, 0.0), radius=0.25, circles=[(2.0, 0.0, 0.25)])
    assert hit == 0 and toi == pytest.approx(1.5 / 1.6, abs=1e-12)
    # exactly at the end of the step (s = 1) counts; a hair short of it does not
    assert one((0.0, 0.0), (1.5, 0.0), radius=0.25, circles=[(2.0, 0.0, 0.25)]) == (1.0, 0)
    assert one((0.0, 0.0), (1.5 - 1e-9, 0.0), radius=0.25,
               circles=[(2.0, 0.0, 0.25)]) == (math.inf, -1)
    assert one((0.0, 0.0), (1.75, 0.0), radius=0.25, segments=[(2.0, -1, 2.0, 1)]) == (1.0, 0)
    toi, hit = one((0.0, 0.0), (1.8, 0.0), radius=0.25, segments=[(2.0, -1, 2.0, 1)])
    assert hit == 0 and toi == pytest.approx(1.75 / 1.8, abs=1e-12)


def test_parallel_movers_never_touch():
    assert one((0.0, 0.0), (1.0, 0.0), circles=[(0.0, 0.7, 0.3, 1.0, 0.0)]) == (math.inf, -1)
    # static pair, no relative motion
    assert one((0.0, 0.0), (0.0, 0.0), circles=[(1.0, 0.0, 0.3)]) == (math.inf, -1)
    # moving along a wall at a constant clearance
    assert one((0.0, 0.5), (3.0, 0.0), segments=[(-5.0, 0.0, 5.0, 0.0)]) == (math.inf, -1)


def test_already_overlapping_is_zero():
    assert one((0.0, 0.0), (1.0, 0.0), circles=[(0.5, 0.0, 0.3)]) == (0.0, 0)
    assert one((0.0, 0.0), (-1.0, 0.0), circles=[(0.6, 0.0, 0.3)]) == (0.0, 0)  # exactly touching
    assert one((0.0, 0.0), (-1.0, 0.0), segments=[(0.2, -1.0, 0.2, 1.0)]) == (0.0, 0)
    assert one((0.0, 0.0), (0.0, 0.0), segments=[(0.3, -1.0, 0.3, 1.0)]) == (0.0, 0)  # touching


def test_grazing_path_just_outside_misses():
    # passing an obstacle at a clearance of 1e-6 m
    assert one((0.0, 0.6 + 1e-6), (5.0, 0.0), circles=[(2.5, 0.0, 0.3)]) == (math.inf, -1)
    # exactly grazing counts as touching
    toi, hit = one((0.0, 0.5), (4.0, 0.0), radius=0.25, circles=[(2.0, 0.0, 0.25)])
    assert hit == 0 and toi == pytest.approx(0.5, abs=1e-12)
    # past a wall's end point at a clearance of 1e-6 m
    assert one((0.0, 0.0), (5.0, 0.0),
               segments=[(2.5, 0.3 + 1e-6, 2.5, 3.0)]) == (math.inf, -1)
    # alongside a wall at a clearance of 1e-6 m
    assert one((0.0, 0.3 + 1e-6), (5.0, 0.0),
               segments=[(-1.0, 0.0, 6.0, 0.0)]) == (math.inf, -1)


def test_self_and_invalid_are_ignored():
    body = (0.0, 0.0, 0.3, 1.0, 0.0)
    other = (2.0, 0.0, 0.3)
    assert one((0.0, 0.0), (1.0, 0.0), circles=[body, other], self_idx=0) == (math.inf, -1)
    toi, hit = one((0.0, 0.0), (2.0, 0.0), circles=[body, other], self_idx=0)
    assert hit == 1 and toi == pytest.approx(0.7, abs=1e-12)
    assert one((0.0, 0.0), (2.0, 0.0), circles=[body, other], self_idx=-1) == (0.0, 0)
    assert one((0.0, 0.0), (2.0, 0.0), circles=[body, other], self_idx=0,
               circ_valid=[True, False]) == (math.inf, -1)
    # an invalid mover reports nothing, even when overlapping
    assert one((0.0, 0.0), (2.0, 0.0), circles=[other], valid=False) == (math.inf, -1)
    assert one((2.0, 0.0), (2.0, 0.0), circles=[other], valid=False) == (math.inf, -1)


def test_earliest_hit_wins():
    circles = [(4.0, 0.0, 0.2), (2.0, 0.1, 0.2), (3.0, 0.0, 0.2)]
    segments = [(5.0, -1.0, 5.0, 1.0), (1.5, -1.0, 1.5, 1.0)]
    toi, hit = one((0.0, 0.0), (6.0, 0.0), circles=circles, segments=segments)
    assert hit == 3 + 1 and toi == pytest.approx(1.2 / 6.0, abs=1e-12)
    toi, hit = one((0.0, 0.0), (6.0, 0.0), circles=circles, segments=segments[:1])
    assert hit == 1 and toi == pytest.approx((2.0 - math.sqrt(0.25 - 0.01)) / 6.0, abs=1e-12)
    # ties (two bodies touched at the same instant) go to the lower index
    toi, hit = one((0.0, 0.0), (2.0, 0.0), circles=[(1.5, 0.5, 0.2), (1.5, -0.5, 0.2)])
    assert hit == 0


def test_batch_serial_equals_parallel_and_contact_points():
    rng = np.random.default_rng(11)
    E, A, C, W = 9, 3, 10, 4
    assert E >= PARALLEL_MIN_ENVS  # the whole batch takes the parallel twin, one env the serial
    scene = (rng.uniform(-4, 4, (E, A, 2)), rng.normal(0, 2, (E, A, 2)),
             rng.uniform(0.1, 0.4, (E, A)), rng.random((E, A)) < 0.8,
             rng.uniform(-5, 5, (E, C, 2)), rng.normal(0, 0.5, (E, C, 2)),
             rng.uniform(0.1, 0.6, (E, C)), rng.random((E, C)) < 0.9,
             np.array([0, -1, 3]), rng.uniform(-5, 5, (E, W, 4)))
    toi, hit = run_swept(*scene)  # parallel
    for e in range(E):
        t1, h1 = run_swept(*(x[e:e + 1] if i != 8 else x for i, x in enumerate(scene)))
        np.testing.assert_array_equal(t1[0], toi[e])
        np.testing.assert_array_equal(h1[0], hit[e])
    # at the contact time the mover touches the body it names
    p0, disp, radius = scene[:3]
    pts = p0 + np.minimum(toi, 1.0)[..., None] * disp  # centres at their time of impact
    for e, a in zip(*np.nonzero(np.isfinite(toi) & (toi > 0)), strict=True):
        c = hit[e, a]
        if c < C:
            q = scene[4][e, c] + toi[e, a] * scene[5][e, c]
            assert np.hypot(*(pts[e, a] - q)) == pytest.approx(radius[e, a] + scene[6][e, c])
        else:
            d = _point_segment_distance(*pts[e, a], *scene[9][e, c - C])
            assert d == pytest.approx(radius[e, a])


def test_scalar_helpers():
    assert circle_toi(-2.0, 0.0, 4.0, 0.0, 1.0) == pytest.approx(0.25)
    assert circle_toi(-2.0, 0.0, 0.5, 0.0, 1.0) == math.inf
    assert segment_toi(0.0, 0.0, 4.0, 0.0, 0.5, 2.5, -1.0, 2.5, 1.0) == pytest.approx(0.5)
    # a zero-length segment is a point
    assert segment_toi(0.0, 0.0, 4.0, 0.0, 0.5, 2.5, 0.0, 2.5, 0.0) == pytest.approx(0.5)
