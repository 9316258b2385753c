"""LiDAR kernel vs a slow, obvious reference (plain Python, every ray against every object).

Near-degenerate rays (tangent to a circle, through a segment end point, almost parallel to a
segment, origin on a circle or on a segment) can flip between hit and miss with the last bit of
rounding, so the reference returns a bracket per ray: ``hi`` counts only the unambiguous hits,
``lo`` also counts the ambiguous ones (at their smallest possible distance). The kernel must lie
in [lo - 1e-6, hi + 1e-6]; for an ordinary ray lo == hi and that is plain equality to 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hamron.sim.lidar import LidarParams, LidarRobots, LidarWorld, lidar_points, lidar_scan
from hamron.sim.observation import lidar_angles
from hamron.sim.parallel import PARALLEL_MIN_ENVS

TOL = 1e-6
AMB = 1e-9  # m (or m^2): a quantity this close to a hit/miss boundary is "ambiguous"


# ----------------------------------------------------------------------------- reference


def _point_segment_distance(ox, oy, x1, y1, x2, y2):
    sx, sy = x2 - x1, y2 - y1
    L2 = sx * sx + sy * sy
    lam = 0.0 if L2 == 0 else min(max(((ox - x1) * sx + (oy - y1) * sy) / L2, 0.0), 1.0)
    return math.hypot(ox - x1 - lam * sx, oy - y1 - lam * sy)


def ref_ray(ox, oy, theta, circles, valid, self_idx, segments, max_range):
    """(lo, hi) range bracket of one ray at world angle theta; see the module docstring."""
    ux, uy = math.cos(theta), math.sin(theta)
    lo = hi = max_range
    for i, (cx, cy, r) in enumerate(circles):
        if not valid[i] or i == self_idx:
            continue
        fx, fy = ox - cx, oy - cy
        c = fx * fx + fy * fy - r * r
        if c <= -AMB:
            return 0.0, 0.0  # inside: every ray is 0
        if c <= AMB:
            lo = 0.0  # on the circle: may count as inside
        b = fx * ux + fy * uy
        disc = b * b - c
        if disc < -AMB:
            continue
        t = -b - math.sqrt(max(disc, 0.0))  # nearer root of t^2 + 2bt + c = 0
        if t < -AMB:
            continue  # circle behind the ray
        t = max(t, 0.0)
        if disc > AMB and c > AMB:
            hi = min(hi, t)
        lo = min(lo, t)
    for x1, y1, x2, y2 in segments:
        sx, sy = x2 - x1, y2 - y1
        L = math.hypot(sx, sy)
        if L == 0.0:
            continue  # zero length: never hit
        qx, qy = x1 - ox, y1 - oy
        denom = ux * sy - uy * sx  # u x s
        sin = denom / L
        if abs(sin) < 1e-6:
            # (nearly) parallel: the kernel may miss it (documented), or hit it with a distance
            # whose rounding error grows like 1/sin; bound it from below
            err = 1e-13 * (math.hypot(qx, qy) + L) / max(abs(sin), 1e-12)
            lo = min(lo, max(0.0, _point_segment_distance(ox, oy, x1, y1, x2, y2) - err))
            continue
        t = (qx * sy - qy * sx) / denom
        v = (qx * uy - qy * ux) / denom
        band_v = (AMB + 1e-12 * (math.hypot(qx, qy) + L) / abs(sin)) / L
        if t < -AMB or v < -band_v or v > 1 + band_v:
            continue
        if t >= AMB and band_v <= v <= 1 - band_v:
            hi = min(hi, t)
        lo = min(lo, max(t, 0.0))
    return min(lo, max_range), min(hi, max_range)


def ref_scan(origin, yaw, circles, circle_valid, self_circle, segments, ray_angles, max_range):
    """[E, R, n] lo and hi brackets, by brute force over every ray and every object."""
    E, R = yaw.shape
    n = len(ray_angles)
    lo = np.empty((E, R, n))
    hi = np.empty((E, R, n))
    for e in range(E):
        for r in range(R):
            for k in range(n):
                lo[e, r, k], hi[e, r, k] = ref_ray(
                    float(origin[e, r, 0]), float(origin[e, r, 1]),
                    float(yaw[e, r]) + float(ray_angles[k]),
                    circles[e].tolist(), circle_valid[e].tolist(), int(self_circle[r]),
                    segments[e].tolist(), max_range)
    return lo, hi


def run_scan(origin, yaw, circles, circle_valid, self_circle, segments, ray_angles, max_range):
    E, R = yaw.shape
    out = np.full((E, R, len(ray_angles)), np.nan)  # must be written fully
    robots = LidarRobots(origin=np.ascontiguousarray(origin, dtype=np.float64),
                         yaw=np.ascontiguousarray(yaw, dtype=np.float64),
                         self_circle=np.ascontiguousarray(self_circle, dtype=np.int64))
    segments = np.ascontiguousarray(segments, dtype=np.float64).reshape(E, -1, 4)
    world = LidarWorld(circles=np.ascontiguousarray(circles, dtype=np.float64).reshape(E, -1, 3),
                       circle_valid=np.ascontiguousarray(circle_valid, dtype=np.bool_).reshape(E, -1),
                       segments=segments, two_sided=segments.shape[1])
    params = LidarParams(ray_angles=np.ascontiguousarray(ray_angles, dtype=np.float64),
                         max_range=float(max_range))
    lidar_scan(robots, world, params, out)
    return out


def check_against_reference(*scene):
    out = run_scan(*scene)
    lo, hi = ref_scan(*scene)
    max_range = scene[-1]
    assert not np.isnan(out).any()
    assert (out >= 0).all() and (out <= max_range).all()
    bad = (out < lo - TOL) | (out > hi + TOL)
    if bad.any():
        idx = tuple(np.argwhere(bad)[0])
        raise AssertionError(f"ray {idx}: kernel {out[idx]!r}, reference in [{lo[idx]!r}, "
                             f"{hi[idx]!r}]; {bad.sum()} of {bad.size} rays off")
    return out, lo, hi


# ----------------------------------------------------------------------------- random scenes

coord = st.floats(-7.0, 7.0, allow_nan=False)
mostly_true = st.sampled_from([True, True, True, False])


@st.composite
def scenes(draw):
    E = draw(st.integers(1, 3))
    R = draw(st.integers(1, 3))
    C = draw(st.integers(0, 6))
    W = draw(st.integers(0, 4))
    fov = draw(st.sampled_from([90.0, 230.0, 360.0]))
    n = draw(st.sampled_from([1, 2, 5, 36, 90, 230] if fov != 360.0 else [1, 3, 36, 120, 360]))
    if draw(st.integers(0, 9)) == 0:  # unevenly spaced, unsorted rays: the no-culling path
        ray_angles = np.array(draw(st.lists(st.floats(-4.0, 4.0), min_size=1, max_size=40)))
    else:
        ray_angles = lidar_angles(fov, n)
    max_range = draw(st.floats(0.5, 8.0))

    def arr(shape, elements):
        return np.array(draw(st.lists(elements, min_size=int(np.prod(shape)),
                                      max_size=int(np.prod(shape))))).reshape(shape)

    origin = arr((E, R, 2), st.floats(-5.0, 5.0))
    yaw = arr((E, R), st.floats(-4.0, 4.0))
    circles = np.concatenate([arr((E, C, 2), coord), arr((E, C, 1), st.floats(0.0, 2.0))], -1)
    # some circles near an origin: containing it, touching it, or just outside
    for e in range(E):
        for i in range(C):
            mode = draw(st.sampled_from(["free", "free", "near"]))
            if mode == "near":
                r_i = draw(st.integers(0, R - 1))
                ang = draw(st.floats(-math.pi, math.pi))
                rad = draw(st.floats(0.05, 1.5))
                dist = rad * draw(st.sampled_from([0.0, 0.5, 1.0, 1.0 + 1e-9, 1.01, 2.0]))
                circles[e, i] = (origin[e, r_i, 0] + dist * math.cos(ang),
                                 origin[e, r_i, 1] + dist * math.sin(ang), rad)
    valid = arr((E, C), mostly_true) if C else np.zeros((E, 0), bool)
    # the robots' own bodies go last, as the simulator concatenates them
    bodies = np.concatenate([origin, np.full((E, R, 1), 0.3)], -1)
    circles = np.concatenate([circles, bodies], 1)
    valid = np.concatenate([valid, np.ones((E, R), bool)], 1)
    own = draw(st.lists(mostly_true, min_size=R, max_size=R))
    self_circle = np.array([C + r if own[r] else -1 for r in range(R)], dtype=np.int64)
    segments = arr((E, W, 4), coord)
    if draw(st.booleans()):  # the arena border
        L = 6.0
        border = np.array([[-L, -L, L, -L], [L, -L, L, L], [L, L, -L, L], [-L, L, -L, -L]])
        segments = np.concatenate([segments, np.broadcast_to(border, (E, 4, 4))], 1)
    return origin, yaw, circles, valid, self_circle, segments, ray_angles, max_range


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_matches_reference_on_random_scenes(scene):
    check_against_reference(*scene)


def test_reference_bracket_is_tight_on_ordinary_scenes():
    """The bracket is not a loophole: on random scenes lo == hi for almost every ray, and the
    kernel then equals the reference to 1e-6."""
    rng = np.random.default_rng(1)
    E, R, C, W = 4, 3, 30, 6
    origin = rng.uniform(-5, 5, (E, R, 2))
    yaw = rng.uniform(-np.pi, np.pi, (E, R))
    circles = np.concatenate([rng.uniform(-6, 6, (E, C, 2)), rng.uniform(0.2, 0.8, (E, C, 1))], -1)
    valid = rng.random((E, C)) < 0.9
    segments = rng.uniform(-6, 6, (E, W, 4))
    for fov in (90.0, 230.0, 360.0):
        out, lo, hi = check_against_reference(origin, yaw, circles, valid,
                                              np.full(R, -1, np.int64), segments,
                                              lidar_angles(fov, 230), 6.0)
        tight = lo == hi
        assert tight.mean() > 0.999
        np.testing.assert_allclose(out[tight], hi[tight], atol=TOL, rtol=0)
        assert (out < 6.0).mean() > 0.3  # the scene is not trivially empty


# ----------------------------------------------------------------------------- golden cases


def scan1(circles=(), segments=(), angles=(0.0,), origin=(0.0, 0.0), yaw=0.0, max_range=6.0,
          valid=None, self_idx=-1):
    """One robot in one environment."""
    circles = np.array(circles, dtype=np.float64).reshape(1, -1, 3)
    C = circles.shape[1]
    valid = np.ones((1, C), bool) if valid is None else np.array(valid, bool).reshape(1, C)
    return run_scan(np.array(origin, dtype=np.float64).reshape(1, 1, 2), np.array([[yaw]]),
                    circles, valid, np.array([self_idx]),
                    np.array(segments, dtype=np.float64).reshape(1, -1, 4),
                    np.array(angles, dtype=np.float64), max_range)[0, 0]


def test_ray_straight_at_circle():
    assert scan1([(3.0, 0.0, 0.5)])[0] == pytest.approx(2.5, abs=1e-12)
    # with a yaw and a ray angle: world direction yaw + angle
    out = scan1([(0.0, -4.0, 1.0)], angles=[-0.5, 0.5], yaw=-math.pi / 2 - 0.5,
                origin=(0.0, 0.0))
    assert out[1] == pytest.approx(3.0, abs=1e-12)
    assert out[0] == 6.0
    # a 360-ray scan sees it in the ray nearest the bearing
    angles = lidar_angles(360.0, 360)
    k = 97
    centre = (-1.0 + 3.0 * math.cos(angles[k]), -1.0 + 3.0 * math.sin(angles[k]), 0.5)
    out = scan1([centre], angles=angles, origin=(-1.0, -1.0))
    assert out[k] == pytest.approx(2.5, abs=1e-9)
    assert out.min() == out[k]
    assert ((out < 6.0) == (np.abs(angles - angles[k]) < math.asin(0.5 / 3.0))).all()


def test_tangent_ray_grazes_and_a_near_miss_misses():
    d, r = 4.0, 1.0
    tangent = math.asin(r / d)
    out = scan1([(d, 0.0, r)], angles=[tangent - 1e-9, tangent, tangent + 1e-7, -tangent + 1e-9])
    tangent_dist = math.sqrt(d * d - r * r)
    assert out[0] == pytest.approx(tangent_dist, abs=1e-3)
    assert out[3] == pytest.approx(tangent_dist, abs=1e-3)
    assert out[1] in (6.0, pytest.approx(tangent_dist, abs=1e-3))  # exactly tangent: either
    assert out[2] == 6.0
    # an exactly representable tangent: circle centre (3, 1), radius 1, ray along +x
    assert scan1([(3.0, 1.0, 1.0)])[0] == 3.0


def test_origin_inside_circle_gives_zero_everywhere():
    angles = lidar_angles(360.0, 72)
    out = scan1([(0.2, 0.1, 0.5), (3.0, 0.0, 0.5)], [(-5, -5, 5, -5)], angles=angles)
    assert (out == 0.0).all()
    # inside an invalid circle: not inside anything
    out = scan1([(0.2, 0.1, 0.5)], angles=angles, valid=[False])
    assert (out == 6.0).all()


def test_ray_at_wall():
    wall = (-6.0, 5.0, 6.0, 5.0)
    assert scan1(segments=[wall], origin=(1.0, 2.0), yaw=math.pi / 2)[0] == pytest.approx(3.0)
    assert scan1(segments=[wall], angles=[math.pi / 4], max_range=10.0)[0] == pytest.approx(
        5 * math.sqrt(2))
    # the nearer of two walls, from either side
    walls = [wall, (-6.0, -1.0, 6.0, -1.0)]
    out = scan1(segments=walls, angles=[math.pi / 2, -math.pi / 2])
    np.testing.assert_allclose(out, [5.0, 1.0])
    # past the end of a wall: no hit
    assert scan1(segments=[(1.0, 1.0, 1.0, 2.0)])[0] == 6.0
    # through its end point exactly: hit
    assert scan1(segments=[(1.0, 0.0, 1.0, 2.0)])[0] == 1.0


def test_arena_border_from_the_centre():
    L = 6.0
    border = [(-L, -L, L, -L), (L, -L, L, L), (L, L, -L, L), (-L, L, -L, -L)]
    angles = lidar_angles(360.0, 360)
    out = scan1(segments=border, angles=angles, max_range=100.0)
    # distance to a square's border along angle a: L / max(|cos a|, |sin a|)
    expect = L / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))
    np.testing.assert_allclose(out, expect, atol=1e-9)


def test_origin_on_a_wall():
    """A centre exactly on a wall sees it at 0 in every (non-parallel) direction, both sides;
    1e-12 m off the wall, only the rays towards it see it."""
    angles = lidar_angles(360.0, 360)  # no ray exactly along the wall
    out = scan1(segments=[(-1.0, 0.0, 1.0, 0.0)], angles=angles)
    assert (out == 0.0).all()
    out = scan1(segments=[(-1.0, 1e-12, 1.0, 1e-12)], angles=angles)
    np.testing.assert_allclose(out[angles > 0], 0.0, atol=1e-9)
    assert (out[angles < 0] == 6.0).all()
    # a hair further off (culling is on for these): the right side, at every orientation
    for gap in (1e-9 * 1.5, 1e-8, 1e-7):
        for rot in np.linspace(-math.pi, math.pi, 60, endpoint=False):
            c, s = math.cos(rot), math.sin(rot)
            n = (-s * gap, c * gap)  # the wall's offset from the origin
            wall = [(n[0] - c, n[1] - s, n[0] + c, n[1] + s)]
            out = scan1(segments=wall, angles=angles, yaw=0.4)
            lo, hi = ref_scan(np.zeros((1, 1, 2)), np.array([[0.4]]), np.zeros((1, 0, 3)),
                              np.zeros((1, 0), bool), np.array([-1]), np.array([wall]), angles,
                              6.0)
            assert ((out >= lo[0, 0] - TOL) & (out <= hi[0, 0] + TOL)).all(), (gap, rot)
            side = np.sin(0.4 + angles - rot)  # > 0: towards the wall
            assert (out[side > 0.01] < 1e-4).all() and (out[side < -0.01] == 6.0).all()


def test_parallel_ray_does_not_hit_segment():
    assert scan1(segments=[(1.0, 0.0, 2.0, 0.0)])[0] == 6.0
    assert scan1(segments=[(1.0, 1.0, 1.0, 1.0)], angles=[math.pi / 4])[0] == 6.0  # zero length


def test_nothing_in_range_gives_max_range():
    out = scan1([(10.0, 0.0, 1.0), (0.0, -7.5, 1.0)], [(-20, 8, 20, 8)],
                angles=lidar_angles(360.0, 90), max_range=6.0)
    assert (out == 6.0).all()
    # range limit: a circle whose near side is just inside / just outside the range
    assert scan1([(7.0 - 1e-6, 0.0, 1.0)])[0] == pytest.approx(6.0 - 1e-6, abs=1e-12)
    assert scan1([(7.0 + 1e-6, 0.0, 1.0)])[0] == 6.0


def test_self_circle_ignored_and_invalid_ignored():
    body = (0.0, 0.0, 0.3)
    other = (2.0, 0.0, 0.5)
    out = scan1([body, other], self_idx=0)
    assert out[0] == pytest.approx(1.5)
    assert scan1([other, body], self_idx=1)[0] == pytest.approx(1.5)
    assert scan1([body, other], self_idx=-1)[0] == 0.0  # without self: inside its own body
    assert scan1([body, other], self_idx=0, valid=[True, False])[0] == 6.0
    assert scan1([(1.0, 0.0, 0.2), other], valid=[False, True])[0] == pytest.approx(1.5)


def test_circle_across_the_pi_wrap_with_360_fov():
    angles = lidar_angles(360.0, 360)  # -pi + 0.5 deg ... pi - 0.5 deg
    # right behind the robot: bearing pi, the seam between the last and the first ray
    out = scan1([(-3.0, 0.0, 0.5)], angles=angles)
    assert out[0] < 6.0 and out[-1] < 6.0
    assert out[0] == pytest.approx(out[-1], abs=1e-9)
    lo, hi = ref_scan(np.zeros((1, 1, 2)), np.zeros((1, 1)), np.array([[(-3.0, 0.0, 0.5)]]),
                      np.ones((1, 1), bool), np.array([-1]), np.zeros((1, 0, 4)), angles, 6.0)
    np.testing.assert_allclose(out, hi[0, 0], atol=TOL)
    assert (out < 6.0).sum() == (hi[0, 0] < 6.0).sum() > 10
    # the same seen through a yaw that puts the world bearing across +-pi
    for yaw in (3.0, -3.0, math.pi, 10.0):
        circ = [(3 * math.cos(yaw + 2.9), 3 * math.sin(yaw + 2.9), 0.5)]
        out = scan1(circ, angles=angles, yaw=yaw)
        lo, hi = ref_scan(np.zeros((1, 1, 2)), np.array([[yaw]]), np.array([circ]),
                          np.ones((1, 1), bool), np.array([-1]), np.zeros((1, 0, 4)), angles,
                          6.0)
        np.testing.assert_allclose(out, hi[0, 0], atol=TOL)
        assert (out < 6.0).sum() > 10
    # a 230 deg fov does not see behind
    out = scan1([(-3.0, 0.0, 0.5)], angles=lidar_angles(230.0, 230))
    assert (out == 6.0).all()


def test_wall_across_the_wrap_and_behind():
    angles = lidar_angles(360.0, 360)
    wall = [(-2.0, -3.0, -2.0, 3.0)]  # behind, spanning the seam
    out = scan1(segments=wall, angles=angles, yaw=0.0)
    lo, hi = ref_scan(np.zeros((1, 1, 2)), np.zeros((1, 1)), np.zeros((1, 0, 3)),
                      np.zeros((1, 0), bool), np.array([-1]), np.array([wall]), angles, 6.0)
    np.testing.assert_allclose(out, hi[0, 0], atol=TOL)
    assert out[0] == pytest.approx(2.0, abs=1e-3) and out[-1] == pytest.approx(2.0, abs=1e-3)


def test_batch_is_independent_and_serial_equals_parallel():
    rng = np.random.default_rng(7)
    E, R, C, W = 9, 3, 20, 5
    assert E >= PARALLEL_MIN_ENVS  # the whole batch takes the parallel twin, one env the serial
    origin = rng.uniform(-5, 5, (E, R, 2))
    yaw = rng.uniform(-np.pi, np.pi, (E, R))
    circles = np.concatenate([rng.uniform(-6, 6, (E, C, 2)), rng.uniform(0.2, 0.8, (E, C, 1))], -1)
    valid = rng.random((E, C)) < 0.8
    segments = rng.uniform(-6, 6, (E, W, 4))
    self_circle = np.array([0, -1, 5])
    angles = lidar_angles(230.0, 230)
    full = run_scan(origin, yaw, circles, valid, self_circle, segments, angles, 6.0)  # parallel
    for e in range(E):
        one = run_scan(origin[e:e + 1], yaw[e:e + 1], circles[e:e + 1], valid[e:e + 1],
                       self_circle, segments[e:e + 1], angles, 6.0)  # serial
        np.testing.assert_array_equal(one[0], full[e])


def test_lidar_points():
    angles = lidar_angles(230.0, 23)
    out = scan1([(2.0, 1.0, 0.7)], angles=angles, origin=(0.5, 0.5), yaw=0.3)
    pts = lidar_points(np.array([0.5, 0.5]), np.array(0.3), out, angles)
    assert pts.shape == (23, 2)
    np.testing.assert_allclose(np.hypot(*(pts - [0.5, 0.5]).T), out)
    hits = out < 6.0
    assert hits.any()
    np.testing.assert_allclose(np.hypot(*(pts[hits] - [2.0, 1.0]).T), 0.7, atol=1e-9)
    batched = lidar_points(np.zeros((2, 3, 2)), np.zeros((2, 3)), np.ones((2, 3, 23)), angles)
    assert batched.shape == (2, 3, 23, 2)
    np.testing.assert_allclose(batched[1, 2, :, 0], np.cos(angles))


def test_rays_a_hair_apart_still_see_what_is_ahead():
    """A ray step of 1e-52 rad makes the culling window's ray indices overflow an int unless
    clamped first (found by the random-scene test)."""
    origin, yaw = np.array([[[-1.0, 0.0]]]), np.zeros((1, 1))
    circles, valid = np.array([[[0.0, 0.0, 0.3]]]), np.ones((1, 1), bool)
    out = run_scan(origin, yaw, circles, valid, np.array([-1]), np.zeros((1, 0, 4)), np.array([0.0, 1e-52]), 1.0)
    np.testing.assert_allclose(out[0, 0], [0.7, 0.7])
