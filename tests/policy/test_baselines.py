"""Non-learned baselines: unit tests on synthetic observations, then closed-loop runs in the env.

The slow references here are deliberately plain: membership in the truncated velocity obstacle
by its definition (exists t in [0, tau] with |t v - p| <= r), and brute-force grids for the LPs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hamron.policy.base import Policy
from hamron.policy.baselines import (
    BASELINE_NAMES,
    OrcaParams,
    OrcaPolicy,
    SocialForcePolicy,
    StraightToGoal,
    make_baseline,
)
from hamron.policy.orca import lidar_obstacle_points, orca_halfplane, solve_lp
from hamron.sim.config import SimConfig
from hamron.sim.observation import (
    NODE_RADIUS,
    NODE_TRAJ_START,
    NODE_TYPES,
    STATE_DIM,
    Observation,
    S,
    lidar_angles,
    node_dim,
)

SIM = SimConfig()
DT = SIM.dt
RADIUS = SIM.robot.radius
SPEED = SIM.robot.pref_speed


# --------------------------------------------------------------------------- synthetic observations


def make_obs(
    goals,
    vel=None,
    neighbours=None,
    lidar=None,
    active=None,
    pref=SPEED,
    radius=RADIUS,
    n_slots=None,
    sim: SimConfig = SIM,
) -> Observation:
    """A flat batch [B] built by hand.

    ``goals [B, 2]`` and ``vel [B, 2]`` in the robot frame; ``neighbours[b]`` a list of
    ``(kind, p0, velocity, radius)`` with kind "robot" or "human", p0 and velocity in the robot
    frame (predictions p_k = p0 + k dt v); ``lidar [B, n_rays]`` ranges (default: nothing hit).
    """
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
    B = goals.shape[0]
    vel = np.zeros((B, 2)) if vel is None else np.asarray(vel, dtype=np.float64).reshape(B, 2)
    neighbours = [[] for _ in range(B)] if neighbours is None else neighbours
    horizon = sim.detection.horizon
    N = n_slots if n_slots is not None else 1 + max((len(n) for n in neighbours), default=0)
    state = np.zeros((B, STATE_DIM), np.float32)
    state[:, S["goal_x"]] = goals[:, 0]
    state[:, S["goal_y"]] = goals[:, 1]
    state[:, S["goal_dist"]] = np.hypot(goals[:, 0], goals[:, 1])
    state[:, S["vel_x"]] = vel[:, 0]
    state[:, S["vel_y"]] = vel[:, 1]
    state[:, S["yaw_cos"]] = 1.0
    state[:, S["radius"]] = radius
    state[:, S["pref_speed"]] = np.broadcast_to(np.asarray(pref, np.float32).reshape(-1), (B,))
    nodes = np.zeros((B, N, node_dim(horizon)), np.float32)
    mask = np.zeros((B, N), bool)
    nodes[:, 0, NODE_TYPES.index("ego")] = 1.0
    nodes[:, 0, NODE_RADIUS] = radius
    mask[:, 0] = True
    steps = np.arange(horizon + 1)[:, None] * DT  # [T, 1]
    for b, agents in enumerate(neighbours):
        for j, (kind, p0, v, r) in enumerate(agents, start=1):
            traj = np.asarray(p0, float)[None] + steps * np.asarray(v, float)[None]  # [T, 2]
            nodes[b, j, NODE_TYPES.index(kind)] = 1.0
            nodes[b, j, NODE_RADIUS] = r
            nodes[b, j, NODE_TRAJ_START:] = traj.reshape(-1)
            mask[b, j] = True
    if lidar is None:
        lidar = np.full((B, sim.lidar.num_rays), sim.lidar.max_range, np.float32)
    active = np.ones(B, bool) if active is None else np.asarray(active, bool)
    return Observation(lidar=np.asarray(lidar, np.float32), state=state, nodes=nodes, mask=mask, active=active)


def wall_scan(x_wall: float | None = None, y_wall: float | None = None, sim: SimConfig = SIM):
    """LiDAR ranges [n_rays] (from the robot's centre) of an infinite wall at x = x_wall or
    y = y_wall in the robot frame."""
    ang = lidar_angles(sim.lidar.fov_deg, sim.lidar.num_rays)
    r = np.full(ang.shape, np.inf)
    c, s = np.cos(ang), np.sin(ang)
    if x_wall is not None:
        with np.errstate(divide="ignore"):
            t = x_wall / c
        r = np.where((t > 0) & np.isfinite(t), t, r)
    if y_wall is not None:
        with np.errstate(divide="ignore"):
            t = y_wall / s
        r = np.minimum(r, np.where((t > 0) & np.isfinite(t), t, np.inf))
    return np.minimum(r, sim.lidar.max_range).astype(np.float32)


# ----------------------------------------------------------------------------- slow references


def in_vo(v, p, r, tau) -> bool:
    """v is in VO^tau(p, r) by definition: exists t in [0, tau] with |t v - p| <= r."""
    v, p = np.asarray(v, float), np.asarray(p, float)
    vv = v @ v
    t = 0.0 if vv == 0 else min(max((v @ p) / vv, 0.0), tau)
    return float(np.linalg.norm(t * v - p)) <= r


def dist_to_vo(w, p, r, tau) -> float:
    """Distance from w outside VO^tau to it: VO is the union of D(s p, s r) over s >= 1/tau, and
    |w - s p| - s r is convex in s, so a ternary search finds the minimum."""
    w, p = np.asarray(w, float), np.asarray(p, float)

    def g(s):
        return float(np.linalg.norm(w - s * p)) - s * r

    lo, hi = 1.0 / tau, 1.0 / tau + 100.0
    for _ in range(200):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        if g(m1) < g(m2):
            hi = m2
        else:
            lo = m1
    return max(g(lo), 0.0)


def depth_in_vo(w, p, r, tau, n_dirs=1440) -> float:
    """Distance from w inside the (convex) VO to its boundary: the shortest exit over rays."""
    best = np.inf
    for th in np.linspace(0, 2 * np.pi, n_dirs, endpoint=False):
        d = np.array([np.cos(th), np.sin(th)])
        lo, hi = 0.0, 1.0
        while in_vo(w + hi * d, p, r, tau):
            hi *= 2.0
            if hi > 1e3:
                break
        if hi > best:
            hi = best
            if in_vo(w + hi * d, p, r, tau):
                continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if in_vo(w + mid * d, p, r, tau):
                lo = mid
            else:
                hi = mid
        best = min(best, hi)
    return best


def brute_force_lp(points, normals, vmax, v_pref, n_hard=0, h=0.01):
    """Grid over the disc: the best feasible candidate's distance to v_pref (inf if none), and
    the least maximal soft violation among candidates feasible for the hard constraints."""
    xs = np.arange(-vmax, vmax + h / 2, h)
    g = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    g = g[np.hypot(g[:, 0], g[:, 1]) <= vmax]  # [G, 2]
    viol = ((points[None] - g[:, None]) * normals[None]).sum(-1)  # [G, K]
    ok = (viol <= 0).all(1)
    dist = np.hypot(*(g - v_pref).T)
    best_feasible = dist[ok].min() if ok.any() else np.inf
    hard_ok = (viol[:, :n_hard] <= 0).all(1)
    soft = np.maximum(viol[:, n_hard:].max(1, initial=0.0), 0.0)
    best_violation = soft[hard_ok].min() if hard_ok.any() else np.inf
    return best_feasible, best_violation, g, viol


def max_violation(v, points, normals):
    return float(((points - v) * normals).sum(-1).max(initial=-np.inf))


# -------------------------------------------------------------------------------- straight to goal


def test_straight_points_at_goal_at_pref_speed():
    goals = np.array([[5.0, 0.0], [0.0, -3.0], [-2.0, 2.0], [3.0, 4.0]])
    a = StraightToGoal(SIM).act(make_obs(goals))
    assert a.shape == (4, 2)
    np.testing.assert_allclose(np.hypot(a[:, 0], a[:, 1]), SPEED, rtol=1e-6)
    unit = goals / np.hypot(goals[:, 0], goals[:, 1])[:, None]
    np.testing.assert_allclose(a, unit * SPEED, atol=1e-6)


def test_straight_does_not_overshoot():
    goals = np.array([[0.1, 0.0], [0.0, 0.2], [0.0, 0.0], [0.15, -0.1]])
    a = StraightToGoal(SIM).act(make_obs(goals))
    # one step of the command lands exactly on the goal
    np.testing.assert_allclose(a * DT, goals, atol=1e-6)


def test_straight_inactive_is_zero():
    a = StraightToGoal(SIM).act(make_obs([[5.0, 0.0], [1.0, 1.0]], active=[False, True]))
    np.testing.assert_array_equal(a[0], 0.0)
    assert np.hypot(*a[1]) > 0


# ------------------------------------------------------------------------------ ORCA half-planes


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    dist=st.floats(0.7, 6.0),
    ang=st.floats(-math.pi, math.pi),
    wx=st.floats(-2.0, 2.0),
    wy=st.floats(-2.0, 2.0),
    tau=st.floats(0.5, 5.0),
)
def test_orca_halfplane_is_nearest_vo_boundary(dist, ang, wx, wy, tau):
    """u takes w to the VO^tau boundary by the shortest way, n is the outward normal there."""
    r = 0.6
    p = np.array([dist * math.cos(ang), dist * math.sin(ang)])
    w = np.array([wx, wy])
    ux, uy, nx, ny = orca_halfplane(p[0], p[1], w[0], w[1], r, tau, DT)
    u, n = np.array([ux, uy]), np.array([nx, ny])
    assert abs(np.linalg.norm(n) - 1) < 1e-9
    b = w + u  # the boundary point
    eps = 1e-6
    assert in_vo(b - eps * n, p, r, tau) and not in_vo(b + eps * n, p, r, tau)
    if in_vo(w, p, r, tau):
        assert u @ n >= -1e-9  # pushed outward
        assert np.linalg.norm(u) <= depth_in_vo(w, p, r, tau) + 1e-3
    else:
        assert u @ n <= 1e-9
        assert abs(np.linalg.norm(u) - dist_to_vo(w, p, r, tau)) < 1e-6


def test_orca_halfplane_overlap_separates_within_one_step():
    p = np.array([0.4, 0.1])  # combined radius 0.6: overlapping
    ux, uy, nx, ny = orca_halfplane(p[0], p[1], 0.0, 0.0, 0.6, 3.0, DT)
    v = np.array([ux, uy])  # the boundary velocity leaves D(p, r) after exactly dt
    assert abs(np.linalg.norm(v * DT - p) - 0.6) < 1e-9
    assert np.array([nx, ny]) @ p < 0  # away from the other


# ------------------------------------------------------------------------------------- the LPs


halfplane_sets = st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(-1.2, 0.9)), min_size=1, max_size=8)


def _planes(spec):
    ang = np.array([a for a, _ in spec])
    off = np.array([c for _, c in spec])
    normals = np.stack([np.cos(ang), np.sin(ang)], -1)
    return normals * off[:, None], normals  # {v : v . n >= off}


@settings(max_examples=150, deadline=None)
@given(spec=halfplane_sets, px=st.floats(-2.0, 2.0), py=st.floats(-2.0, 2.0))
def test_lp_matches_grid_search(spec, px, py):
    points, normals = _planes(spec)
    vmax, pref = 1.0, np.array([px, py])
    v, feasible = solve_lp(points, normals, vmax, pref)
    best_feasible, best_violation, _, _ = brute_force_lp(points, normals, vmax, pref)
    assert np.all(np.isfinite(v)) and np.linalg.norm(v) <= vmax + 1e-9
    if feasible:
        assert max_violation(v, points, normals) <= 1e-7
        assert np.linalg.norm(v - pref) <= best_feasible + 1e-7
    else:
        assert best_feasible == np.inf  # no grid point is feasible either
        # 3D fallback: least maximal violation
        assert max_violation(v, points, normals) <= best_violation + 1e-7
        assert max_violation(v, points, normals) > 0


@settings(max_examples=100, deadline=None)
@given(
    hard=st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(-1.0, 0.3)), max_size=3),
    soft=halfplane_sets,
    px=st.floats(-2.0, 2.0),
    py=st.floats(-2.0, 2.0),
)
def test_lp_fallback_keeps_hard_constraints(hard, soft, px, py):
    spec = hard + soft
    points, normals = _planes(spec)
    nh = len(hard)
    v, feasible = solve_lp(points, normals, 1.0, [px, py], n_hard=nh)
    best_feasible, best_violation, g, viol = brute_force_lp(points, normals, 1.0, np.array([px, py]), nh)
    hard_feasible_on_grid = nh == 0 or (viol[:, :nh] <= 0).all(1).any()
    if feasible:
        assert max_violation(v, points, normals) <= 1e-7
        assert np.linalg.norm(v - np.array([px, py])) <= best_feasible + 1e-7
    elif hard_feasible_on_grid:
        if nh:
            assert max_violation(v, points[:nh], normals[:nh]) <= 1e-7
        soft_v = max(max_violation(v, points[nh:], normals[nh:]), 0.0)
        assert soft_v <= best_violation + 1e-7


def test_lp_infeasible_opposite_halfplanes_splits_the_violation():
    points = np.array([[0.5, 0.0], [-0.3, 0.0]])
    normals = np.array([[1.0, 0.0], [-1.0, 0.0]])  # x >= 0.5 and x <= -0.3
    v, feasible = solve_lp(points, normals, 1.0, [0.0, 0.7])
    assert not feasible
    assert abs(v[0] - 0.1) < 1e-9  # both violated by 0.4


# ------------------------------------------------------------------------------------ ORCA policy


def test_orca_without_neighbours_returns_preferred_velocity():
    goals = np.array([[5.0, 0.0], [1.0, 2.0], [0.1, 0.1], [0.5, -3.0]])
    obs = make_obs(goals, vel=[[1.0, 0.0], [0.0, 0.0], [0.3, 0.3], [0.5, 0.0]])
    a = OrcaPolicy(SIM).act(obs)
    np.testing.assert_allclose(a, StraightToGoal(SIM).act(obs), atol=1e-6)


@pytest.mark.parametrize("kind", ["robot", "human"])
def test_orca_head_on_leaves_the_velocity_obstacle(kind):
    params = OrcaParams()
    # the other comes straight at us: relative velocity points into the VO
    p_b, v_b = np.array([2.0, 0.0]), np.array([-1.0, 0.0])
    v_a = np.array([1.0, 0.0])
    obs = make_obs([[6.0, 0.0]], vel=[v_a], neighbours=[[(kind, p_b, v_b, RADIUS)]])
    a = OrcaPolicy(SIM, params).act(obs)[0].astype(float)
    r = 2 * RADIUS + params.safety_margin
    tau = params.time_horizon
    assert in_vo(v_a - v_b, p_b, r, tau)  # the straight course would collide
    ux, uy, nx, ny = orca_halfplane(*p_b, *(v_a - v_b), r, tau, DT)
    resp = params.robot_responsibility if kind == "robot" else params.human_responsibility
    q = v_a + resp * np.array([ux, uy])
    assert (a - q) @ np.array([nx, ny]) >= -1e-5  # the ORCA half-plane holds
    assert np.linalg.norm(a) <= SPEED + 1e-6
    if kind == "human":  # full responsibility: our velocity alone leaves the VO
        assert not in_vo(a - v_b + 1e-4 * np.array([nx, ny]), p_b, r, tau)
    else:  # the other robot, seeing the mirror image, completes the avoidance
        other = -a  # it commands what we do, in its frame: ours rotated by pi
        assert not in_vo(a - other + 1e-4 * np.array([nx, ny]), p_b, r, tau)


@pytest.mark.parametrize("offset", [0.0, 0.15, -0.3])
def test_orca_avoids_lidar_obstacle(offset):
    params = OrcaParams()
    ang = lidar_angles(SIM.lidar.fov_deg, SIM.lidar.num_rays)
    # a post of radius 0.2 about 1 m ahead, seen only as LiDAR hits
    c, rp = np.array([1.0, offset]), 0.2
    b = np.cos(ang) * c[0] + np.sin(ang) * c[1]
    disc = b**2 - (c @ c - rp**2)
    lidar = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), SIM.lidar.max_range)
    obs = make_obs([[5.0, 0.0]], vel=[[1.0, 0.0]], lidar=lidar[None])
    a = OrcaPolicy(SIM, params).act(obs)[0].astype(float)
    assert in_vo(np.array([1.0, 0.0]), c, rp + RADIUS, params.obstacle_horizon)  # straight hits
    assert np.linalg.norm(a - [1.0, 0.0]) > 0.05  # so it reacts: slows or swerves
    # no contact with the post within the obstacle horizon (the policy sees it as points)
    assert not in_vo(a, c, rp + RADIUS, params.obstacle_horizon)


def test_lidar_obstacle_points_cover_the_seen_surface():
    """Thinned hits: nearest first, capped, and every hit within spacing of a kept point."""
    ang = lidar_angles(SIM.lidar.fov_deg, SIM.lidar.num_rays)
    ranges = wall_scan(x_wall=1.0, y_wall=-0.8).astype(np.float64)
    spacing, max_dist = 0.2, 2.5
    none = np.zeros(0)
    out = np.zeros((200, 2))
    k = lidar_obstacle_points(
        ranges, np.cos(ang), np.sin(ang), SIM.lidar.max_range, max_dist, spacing, none, none, none, 0, 0.15, out
    )
    kept = out[:k]
    hits = ranges < max_dist
    pts = np.stack([ranges[hits] * np.cos(ang[hits]), ranges[hits] * np.sin(ang[hits])], -1)
    assert 0 < k < hits.sum()  # thinned
    d = np.linalg.norm(kept, axis=1)
    assert np.all(np.diff(d) >= -1e-12)  # nearest first
    gap = np.linalg.norm(pts[:, None] - kept[None], axis=-1).min(1)
    assert gap.max() <= spacing + 1e-9
    capped = np.zeros((5, 2))
    assert (
        lidar_obstacle_points(
            ranges, np.cos(ang), np.sin(ang), SIM.lidar.max_range, max_dist, spacing, none, none, none, 0, 0.15, capped
        )
        == 5
    )
    np.testing.assert_allclose(capped, kept[:5])


def test_orca_ignores_lidar_hits_on_detected_agents():
    p_b, v_b = np.array([1.5, 0.3]), np.array([-0.5, 0.0])
    ang = lidar_angles(SIM.lidar.fov_deg, SIM.lidar.num_rays)
    b = np.cos(ang) * p_b[0] + np.sin(ang) * p_b[1]
    disc = b**2 - (p_b @ p_b - RADIUS**2)
    lidar = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), SIM.lidar.max_range)
    nb = [[("human", p_b, v_b, RADIUS)]]
    base = make_obs([[5.0, 0.0]], vel=[[1.0, 0.0]], neighbours=nb)
    seen = make_obs([[5.0, 0.0]], vel=[[1.0, 0.0]], neighbours=nb, lidar=lidar[None])
    pol = OrcaPolicy(SIM)
    np.testing.assert_allclose(pol.act(seen), pol.act(base), atol=1e-6)


def test_orca_reciprocal_pair_is_symmetric():
    """Two robots head-on: each, in its own frame, sees the same picture and turns the same way,
    so in the world they pass on opposite sides (right-hand rule), not into each other."""
    obs = make_obs(
        [[4.0, 0.0], [4.0, 0.0]],
        vel=[[1.0, 0.0], [1.0, 0.0]],
        neighbours=[[("robot", (2.0, 0.0), (-1.0, 0.0), RADIUS)]] * 2,
    )
    a = OrcaPolicy(SIM).act(obs)
    np.testing.assert_allclose(a[0], a[1], atol=1e-6)
    assert abs(a[0, 1]) > 0.05


# ---------------------------------------------------------------------------------- social force


def test_social_force_repels_from_close_neighbour():
    pol = SocialForcePolicy(SIM)
    goal = [[5.0, 0.0]]
    free = pol.act(make_obs(goal, vel=[[1.0, 0.0]]))[0]
    left = pol.act(make_obs(goal, vel=[[1.0, 0.0]], neighbours=[[("human", (0.3, 0.7), (0, 0), 0.3)]]))[0]
    ahead = pol.act(make_obs(goal, vel=[[1.0, 0.0]], neighbours=[[("robot", (0.8, 0.0), (0, 0), 0.3)]]))[0]
    assert left[1] < -0.1  # pushed to the right, away from the neighbour on the left
    assert ahead[0] < free[0] - 0.1  # brakes for the one ahead
    far = pol.act(make_obs(goal, vel=[[1.0, 0.0]], neighbours=[[("human", (0.3, 5.0), (0, 0), 0.3)]]))[0]
    np.testing.assert_allclose(far, free, atol=1e-2)  # exponential decay: negligible far away


def test_social_force_repels_from_lidar_geometry():
    pol = SocialForcePolicy(SIM)
    a = pol.act(make_obs([[5.0, 0.0]], vel=[[1.0, 0.0]], lidar=wall_scan(y_wall=0.6)[None]))[0]
    assert a[1] < -0.1  # a wall 0.6 m to the left pushes right


def test_social_force_relaxes_towards_goal():
    a = SocialForcePolicy(SIM).act(make_obs([[5.0, 0.0]], vel=[[0.0, 0.0]]))[0]
    tau = SIM.human.social_force.tau
    np.testing.assert_allclose(a, [DT / tau * SPEED, 0.0], atol=1e-6)


# --------------------------------------------------------------------------------- every baseline


@pytest.mark.parametrize("cls", [OrcaPolicy, SocialForcePolicy])
def test_turns_to_look_before_driving_into_the_lidar_blind_spot(cls):
    """A goal behind the robot (outside the 230 deg LiDAR): one slow step that way, so the
    yaw (which follows the velocity) turns; once it faces the goal, full speed."""
    pol = cls(SIM)
    margin, slow = pol.params.blind_margin_deg, pol.params.blind_speed
    a = pol.act(make_obs([[-5.0, 0.5], [-1.0, -4.0]], vel=[[0.0, 0.0], [0.0, 0.0]]))
    assert np.all(np.hypot(a[:, 0], a[:, 1]) <= slow + 1e-6)
    assert np.all(np.abs(np.degrees(np.arctan2(a[:, 1], a[:, 0]))) > SIM.lidar.fov_deg / 2 - margin)
    assert a[0, 0] < 0 and a[1, 1] < 0  # towards the goal
    ahead = pol.act(make_obs([[5.0, 0.5]], vel=[[1.0, 0.0]]))
    assert np.hypot(*ahead[0]) > 0.9


def test_registry():
    assert set(BASELINE_NAMES) == {"straight", "social_force", "orca"}
    for name in BASELINE_NAMES:
        pol = make_baseline(name, SIM)
        assert isinstance(pol, Policy) and pol.name == name
    with pytest.raises(ValueError, match="straight.*social_force.*orca"):
        make_baseline("rvo2", SIM)


def random_obs(rng: np.random.Generator, B: int, n_slots: int) -> Observation:
    goals = rng.uniform(-8, 8, (B, 2)) * rng.choice([1.0, 0.01], (B, 1))
    vel = rng.uniform(-1, 1, (B, 2))
    neighbours = []
    for _ in range(B):
        k = int(rng.integers(0, n_slots))
        neighbours.append(
            [
                (
                    str(rng.choice(["robot", "human"])),
                    rng.uniform(-4, 4, 2) * rng.choice([1.0, 0.1]),  # some overlap us
                    rng.uniform(-1.3, 1.3, 2),
                    0.3,
                )
                for _ in range(k)
            ]
        )
    lidar = rng.uniform(0.05, SIM.lidar.max_range, (B, SIM.lidar.num_rays))
    lidar[rng.random(lidar.shape) < 0.5] = SIM.lidar.max_range
    active = rng.random(B) < 0.8
    return make_obs(
        goals, vel, neighbours, lidar, active, pref=rng.uniform(0.2, 1.5, B),
        n_slots=n_slots,
    )  # fmt: skip


@pytest.mark.parametrize("name", BASELINE_NAMES)
def test_outputs_finite_bounded_and_zero_when_inactive(name):
    rng = np.random.default_rng(0)
    pol = make_baseline(name, SIM)
    for _ in range(20):
        obs = random_obs(rng, 30, 12)
        a = pol.act(obs)
        assert a.shape == (30, 2)
        assert np.all(np.isfinite(a))
        pref = obs.state[:, S["pref_speed"]]
        assert np.all(np.hypot(a[:, 0], a[:, 1]) <= pref * (1 + 1e-5))
        np.testing.assert_array_equal(a[~obs.active], 0.0)


# ------------------------------------------------------------------- closed loop in the simulator


def run_episode(scenario, name: str, num_envs: int = 1, seed: int = 0):
    """Run one evaluation episode ('remove' mode) per environment under baseline ``name``.

    Returns the outcome of every robot [E, R] and the smallest centre distance between two
    active robots seen at any step, minus their radii sum (the closest surface gap, m).
    """
    from hamron.sim.env import VectorEnv
    from hamron.sim.state import RUNNING

    env = VectorEnv(scenario, num_envs=num_envs, seed=seed, end_mode="remove")
    obs = env.reset()
    E, R = env.num_envs, env.num_robots
    pol = make_baseline(name, env.config)
    outcome = np.full((E, R), RUNNING, np.int8)
    done = np.zeros(E, bool)
    min_gap = np.inf
    for _ in range(env.config.max_steps):
        actions = pol.act(obs.flat()).reshape(E, R, 2)
        obs, _, _, _, info = env.step(actions)
        ended = (info["outcome"] != RUNNING) & ~done[:, None]
        outcome[ended] = info["outcome"][ended]
        st = env.state
        act = st.robot_active & ~done[:, None] & ~info["env_done"][:, None]
        d = np.linalg.norm(st.robot_pos[:, :, None] - st.robot_pos[:, None], axis=-1)
        d -= st.robot_radius[:, :, None] + st.robot_radius[:, None]
        both = act[:, :, None] & act[:, None] & ~np.eye(R, dtype=bool)[None]
        if both.any():
            min_gap = min(min_gap, float(d[both].min()))
        done |= info["env_done"]
        if done.all():
            break
    return outcome, min_gap


def _scenario(robots, max_steps=100, **kw):
    from hamron.sim.scenario import Agent, Robots, Scenario

    sim = SimConfig(max_steps=max_steps, end_mode="remove")
    return Scenario(
        name="baseline_test",
        robots=Robots(fixed=[Agent(start=s, goal=g) for s, g in robots]),
        sim=sim,
        **kw,
    )


def test_straight_lone_robot_succeeds():
    from hamron.sim.state import SUCCESS

    outcome, _ = run_episode(_scenario([((-4.0, -3.0), (4.0, 3.5))]), "straight")
    assert (outcome == SUCCESS).all()


def test_orca_two_robots_swap_places():
    from hamron.sim.state import SUCCESS

    sc = _scenario([((-4.0, 0.0), (4.0, 0.0)), ((4.0, 0.0), (-4.0, 0.0))])
    outcome, min_gap = run_episode(sc, "orca")
    assert (outcome == SUCCESS).all(), outcome
    assert min_gap > 0.0


def test_orca_ten_robots_circle_swap():
    from hamron.sim.state import SUCCESS

    n, radius = 10, 4.0
    ang = 2 * np.pi * np.arange(n) / n
    starts = np.stack([np.cos(ang), np.sin(ang)], -1) * radius
    robots = [(tuple(s), tuple(-s)) for s in starts]
    outcome, min_gap = run_episode(_scenario(robots, max_steps=300), "orca")
    assert (outcome == SUCCESS).all(), outcome
    assert min_gap > 0.0


def test_orca_random_robot_crossings_without_collision():
    """Six robots with random starts and goals (8 m apart) in an open arena, ten episodes."""
    from hamron.sim.scenario import Robots, Scenario
    from hamron.sim.state import SUCCESS

    sc = Scenario(name="robots_only", robots=Robots(count=6), sim=SimConfig(end_mode="remove"))
    outcome, min_gap = run_episode(sc, "orca", num_envs=10, seed=3)
    assert (outcome == SUCCESS).all(), outcome
    assert min_gap > 0.0
