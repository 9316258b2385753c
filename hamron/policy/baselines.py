"""Non-learned baselines: straight-to-goal, social force and ORCA.

Each acts on the robot's own observation only (LiDAR ranges, intrinsic state, interaction-graph
nodes), batched over a flat agent axis ``[B]``, and returns ``(vx, vy)`` in the robot frame with
norm <= the state's ``pref_speed``; inactive agents get zeros.

- :class:`StraightToGoal`: preferred speed towards the goal, slowing so one step lands on it.
- :class:`SocialForcePolicy`: Helbing-style social force on the robot (goal attraction with
  relaxation time ``tau``, exponential repulsion from detected agents and LiDAR-seen geometry),
  integrated over ``dt``.
- :class:`OrcaPolicy`: ORCA (van den Berg et al. 2011) against the detected agents (constant
  velocity from the predicted trajectory) and LiDAR hit points as static obstacles; the core is
  in :mod:`hamron.policy.orca`.

``make_baseline(name, sim)`` builds one by name (``BASELINE_NAMES``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from hamron.policy.base import Policy
from hamron.policy.orca import orca_batch
from hamron.sim.config import SimConfig, SocialForceConfig
from hamron.sim.observation import (
    NODE_RADIUS,
    NODE_TRAJ_START,
    NODE_TYPES,
    Observation,
    S,
    lidar_angles,
)

_ROBOT_TYPE_COL = NODE_TYPES.index("robot")  # column of the 'robot' one-hot in a node


@dataclass(frozen=True)
class _Inputs:
    """Float64 views of a flat observation that the kernels read."""

    lidar: np.ndarray  # [B, L] (m)
    goal: np.ndarray  # [B, 2] robot frame (m)
    vel: np.ndarray  # [B, 2] robot frame (m/s)
    radius: np.ndarray  # [B] (m)
    pref_speed: np.ndarray  # [B] (m/s)
    node_p0: np.ndarray  # [B, N, 2] observed positions, robot frame (m)
    node_p1: np.ndarray  # [B, N, 2] one-step predictions, robot frame (m)
    node_r: np.ndarray  # [B, N] (m)
    node_is_robot: np.ndarray  # [B, N] bool
    mask: np.ndarray  # [B, N] bool
    active: np.ndarray  # [B] bool


def _inputs(obs: Observation) -> _Inputs:
    if obs.active.ndim != 1:
        raise ValueError(f"expected a flat observation batch [B], got {obs.active.shape}")

    def f64(a):
        return np.ascontiguousarray(a, dtype=np.float64)

    st = obs.state
    nodes = obs.nodes
    return _Inputs(
        lidar=f64(obs.lidar),
        goal=f64(st[:, [S["goal_x"], S["goal_y"]]]),
        vel=f64(st[:, [S["vel_x"], S["vel_y"]]]),
        radius=f64(st[:, S["radius"]]),
        pref_speed=f64(st[:, S["pref_speed"]]),
        node_p0=f64(nodes[:, :, NODE_TRAJ_START : NODE_TRAJ_START + 2]),
        node_p1=f64(nodes[:, :, NODE_TRAJ_START + 2 : NODE_TRAJ_START + 4]),
        node_r=f64(nodes[:, :, NODE_RADIUS]),
        node_is_robot=np.ascontiguousarray(nodes[:, :, _ROBOT_TYPE_COL] > 0.5),
        mask=np.ascontiguousarray(obs.mask, dtype=np.bool_),
        active=np.ascontiguousarray(obs.active, dtype=np.bool_),
    )


def preferred_velocity(goal: np.ndarray, pref_speed: np.ndarray, dt: float) -> np.ndarray:
    """Towards the goal at ``min(pref_speed, dist / dt)``: ``goal [B, 2]``, ``pref_speed [B]`` ->
    ``[B, 2]`` (zero at the goal)."""
    dist = np.hypot(goal[:, 0], goal[:, 1])  # [B]
    speed = np.minimum(pref_speed, dist / dt)
    scale = np.divide(speed, dist, out=np.zeros_like(dist), where=dist > 1e-12)
    return goal * scale[:, None]


def _clip_speed(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    speed = np.hypot(v[:, 0], v[:, 1])
    scale = np.minimum(1.0, np.divide(vmax, speed, out=np.ones_like(speed), where=speed > vmax))
    return v * scale[:, None]


def look_before_moving(v: np.ndarray, fov_deg: float, margin_deg: float, blind_speed: float) -> np.ndarray:
    """Cut to ``blind_speed`` every velocity ``v [B, 2]`` (robot frame) that points more than
    ``fov_deg / 2 - margin_deg`` off the heading, where the LiDAR does not look: the robot's yaw
    follows its velocity, so the slow step turns it to see before it drives there. A no-op
    when the limit reaches 180 deg."""
    limit = math.radians(fov_deg / 2 - margin_deg)
    if limit >= math.pi:
        return v
    v = v.copy()
    blind = np.abs(np.arctan2(v[:, 1], v[:, 0])) > limit  # [B]
    v[blind] = _clip_speed(v[blind], np.full(int(blind.sum()), blind_speed))
    return v


class _LidarPolicy(Policy):
    """Shared set-up: ray directions for the configured LiDAR."""

    def __init__(self, sim: SimConfig):
        super().__init__(sim)
        angles = lidar_angles(sim.lidar.fov_deg, sim.lidar.num_rays)
        self._cos = np.cos(angles)
        self._sin = np.sin(angles)

    def _check(self, inp: _Inputs) -> None:
        if inp.lidar.shape[1] != self._cos.shape[0]:
            raise ValueError(f"observation has {inp.lidar.shape[1]} LiDAR rays, config {self._cos.shape[0]}")


class StraightToGoal(Policy):
    """Preferred speed straight at the goal, slowed to ``goal_dist / dt`` so it never overshoots."""

    name = "straight"

    def act(self, obs: Observation) -> np.ndarray:
        inp = _inputs(obs)
        v = preferred_velocity(inp.goal, inp.pref_speed, self.sim.dt)
        v[~inp.active] = 0.0
        return v.astype(np.float32)


# ----------------------------------------------------------------------------------- social force


@dataclass(frozen=True)
class SocialForceParams:
    """Social force of the robot. Strengths and ranges come from ``SocialForceConfig`` (the
    humans' model); the rest shape how the robot reads its sensors."""

    force: SocialForceConfig | None = None
    """tau (goal relaxation, s), v0/sigma (agent repulsion), u0/r (geometry repulsion); None:
    the simulator's human model, ``sim.human.social_force``."""
    view_angle_deg: float = 100.0
    """Half-angle of the robot's 'field of view' for agent forces (Helbing's 2phi = 200 deg)."""
    out_of_view_weight: float = 0.5
    """Weight of the force from an agent outside that view (behind the robot's heading to goal)."""
    obstacle_dist: float = 3.0
    """LiDAR hits farther than this (m, from the robot's centre) exert no force."""
    cluster_gap: float = 0.3
    """Consecutive hits closer than this (m) belong to one obstacle; each obstacle pushes only
    from its nearest point, as the socialforce package does for an obstacle's point set."""
    agent_filter_tol: float = 0.15
    """Hits within a visible agent's radius plus this (m) are that agent, not geometry."""
    blind_margin_deg: float = 30.0
    """As :attr:`OrcaParams.blind_margin_deg`: turn to look before moving where the LiDAR is blind."""
    blind_speed: float = 0.05
    """Speed (m/s) of such a turn-to-look step."""


@njit(cache=True)
def _social_force_batch(
    lidar, cos_a, sin_a, goal, vel, radius, pref_speed, node_p0, node_r, mask, active,
    max_range, dt, tau, v0, sigma, u0, rr, cos_view, out_weight, obstacle_dist, cluster_gap,
    filter_tol, out,
):  # fmt: skip
    B, L = lidar.shape
    N = node_p0.shape[1]
    vis_x = np.empty(N)
    vis_y = np.empty(N)
    vis_r = np.empty(N)
    for b in range(B):
        if not active[b]:
            out[b, 0] = 0.0
            out[b, 1] = 0.0
            continue
        ra = radius[b]
        vmax = pref_speed[b]
        gx, gy = goal[b, 0], goal[b, 1]
        gd = math.sqrt(gx * gx + gy * gy)
        ex, ey = 0.0, 0.0
        if gd > 1e-12:
            ex, ey = gx / gd, gy / gd
        sp = min(vmax, gd / dt)
        # goal attraction: relax towards the desired velocity
        fx = (ex * sp - vel[b, 0]) / tau
        fy = (ey * sp - vel[b, 1]) / tau
        # agents: V(b) = v0 exp(-b / sigma) of the surface gap b, weighted by the view
        m = 0
        for j in range(1, N):
            if not mask[b, j]:
                continue
            px, py = node_p0[b, j, 0], node_p0[b, j, 1]
            vis_x[m], vis_y[m], vis_r[m] = px, py, node_r[b, j]
            m += 1
            d = math.sqrt(px * px + py * py)
            if d < 1e-9:
                continue
            gap = max(d - ra - node_r[b, j], 0.0)
            mag = v0 / sigma * math.exp(-gap / sigma)
            ux, uy = px / d, py / d
            if gd > 1e-12 and ex * ux + ey * uy < cos_view:
                mag *= out_weight
            fx -= mag * ux
            fy -= mag * uy
        # geometry: U(b) = u0 exp(-b / r) from each LiDAR cluster's nearest point
        best = np.inf
        bx, by = 0.0, 0.0
        prev_ok = False
        prev_x, prev_y = 0.0, 0.0
        for k in range(L + 1):
            ok = False
            hx, hy = 0.0, 0.0
            if k < L:
                rk = lidar[b, k]
                if rk < max_range - 1e-6 and rk < obstacle_dist and math.isfinite(rk):
                    hx, hy = rk * cos_a[k], rk * sin_a[k]
                    ok = True
                    for j in range(m):
                        ddx, ddy = hx - vis_x[j], hy - vis_y[j]
                        lim = vis_r[j] + filter_tol
                        if ddx * ddx + ddy * ddy < lim * lim:
                            ok = False
                            break
            new_cluster = not ok or not prev_ok
            if ok and prev_ok:
                ddx, ddy = hx - prev_x, hy - prev_y
                new_cluster = ddx * ddx + ddy * ddy > cluster_gap * cluster_gap
            if new_cluster and best < np.inf:  # close the running cluster
                gap = max(best - ra, 0.0)
                mag = u0 / rr * math.exp(-gap / rr)
                fx -= mag * bx / best
                fy -= mag * by / best
                best = np.inf
            if ok:
                dist = math.sqrt(hx * hx + hy * hy)
                if dist < best and dist > 1e-9:
                    best = dist
                    bx, by = hx, hy
            prev_ok = ok
            prev_x, prev_y = hx, hy
        vx = vel[b, 0] + dt * fx
        vy = vel[b, 1] + dt * fy
        s = math.sqrt(vx * vx + vy * vy)
        if s > vmax:
            vx, vy = vx * vmax / s, vy * vmax / s
        out[b, 0] = vx
        out[b, 1] = vy


class SocialForcePolicy(_LidarPolicy):
    """The robot as a social-force agent (Helbing & Molnar 1995).

    ``v' = v + dt * F``, ``F = (v_d - v) / tau + sum_agents f + sum_obstacles g``, clipped to the
    preferred speed, with ``v_d`` the straight-to-goal velocity, ``f = (v0 / sigma) e^(-b/sigma)``
    away from each detected agent (``b`` the surface gap, halved outside the view) and
    ``g = (u0 / r) e^(-b/r)`` away from the nearest point of each LiDAR cluster.
    """

    name = "social_force"

    def __init__(self, sim: SimConfig, params: SocialForceParams | None = None):
        super().__init__(sim)
        self.params = params if params is not None else SocialForceParams()

    def act(self, obs: Observation) -> np.ndarray:
        inp = _inputs(obs)
        self._check(inp)
        p = self.params
        f = p.force if p.force is not None else self.sim.human.social_force
        out = np.zeros((inp.active.shape[0], 2))
        _social_force_batch(
            inp.lidar, self._cos, self._sin, inp.goal, inp.vel, inp.radius, inp.pref_speed,
            inp.node_p0, inp.node_r, inp.mask, inp.active,
            float(self.sim.lidar.max_range), float(self.sim.dt),
            f.tau, f.v0, f.sigma, f.u0, f.r,
            math.cos(math.radians(p.view_angle_deg)), p.out_of_view_weight,
            p.obstacle_dist, p.cluster_gap, p.agent_filter_tol, out,
        )  # fmt: skip
        out = look_before_moving(out, self.sim.lidar.fov_deg, p.blind_margin_deg, p.blind_speed)
        return _clip_speed(out, inp.pref_speed).astype(np.float32)


# ------------------------------------------------------------------------------------------ ORCA


@dataclass(frozen=True)
class OrcaParams:
    """ORCA settings; defaults tuned for dt = 0.25 s, 0.3 m bodies and 1 m/s."""

    time_horizon: float = 3.0
    """tau (s): velocities must stay collision-free with agents for this long."""
    min_horizon: float = 0.5
    """When the half-planes leave no velocity, the agents' horizon is halved down to this (s)
    before falling back to the least-violation LP: short-term safety first."""
    obstacle_horizon: float = 1.0
    """tau_obs (s): the same for static obstacles (shorter: the robot may approach walls)."""
    neighbor_dist: float = 5.0
    """Agents whose surface gap exceeds this (m) are ignored."""
    max_neighbors: int = 10
    """At most this many agents, nearest first."""
    obstacle_dist: float = 2.5
    """LiDAR hits farther than this (m, from the robot's centre) are ignored."""
    obstacle_spacing: float = 0.2
    """Hits kept along a surface about this far apart (m), plus each run's two ends."""
    max_obstacle_points: int = 32
    """At most this many obstacle points, nearest first."""
    obstacle_radius: float = 0.0
    """Radius given to each obstacle point (m); the point is on the obstacle's surface."""
    agent_filter_tol: float = 0.15
    """Hits within a visible agent's radius plus this (m) are that agent, not an obstacle."""
    safety_margin: float = 0.1
    """Added to every combined radius (m): slack for discrete steps and estimated velocities."""
    robot_responsibility: float = 0.5
    """Share of avoidance taken against another robot (which runs the same rule)."""
    human_responsibility: float = 1.0
    """Share taken against a human (humans ignore robots: the robot does it all)."""
    right_bias_deg: float = 10.0
    """When a constraint binds, the preferred velocity is turned this far clockwise (to the
    right) before solving: it breaks the mirror symmetry that deadlocks symmetric scenes."""
    blocked_bias_deg: float = 80.0
    """Extra clockwise turn, scaled by how blocked the robot is (1 - the unbiased solution's
    progress along the preferred velocity, clipped to [0, 1])."""
    blind_margin_deg: float = 30.0
    """A velocity more than FoV1/2 minus this (deg) off the heading points where the LiDAR
    cannot see (behind the robot, for 230 deg): it is cut to ``blind_speed`` so the robot turns
    to look (its yaw follows its velocity) before it drives there."""
    blind_speed: float = 0.05
    """Speed (m/s) of such a turn-to-look step."""
    jitter_deg: float = 0.0
    """Plus a uniform random turn in [-jitter, jitter] (deg), drawn per agent and call from the
    policy's own generator: it breaks rotational symmetry too."""


class OrcaPolicy(_LidarPolicy):
    """ORCA on the robot's observation.

    Neighbours: the visible nodes but the ego, at ``p0`` with velocity ``(p1 - p0) / dt`` from
    the predicted trajectory; static obstacles: LiDAR hits (thinned along each surface) as
    motionless points, kept as hard constraints while they are feasible. The robot's own optimisation
    velocity is its current velocity; the result is the velocity closest to straight-to-goal
    inside all ORCA half-planes and the preferred-speed disc (least maximal violation if empty).
    """

    name = "orca"

    def __init__(self, sim: SimConfig, params: OrcaParams | None = None, seed: int | None = 0):
        super().__init__(sim)
        self.params = params if params is not None else OrcaParams()
        self.rng = np.random.default_rng(seed)
        self.last_feasible: np.ndarray | None = None
        """[B] bool after each ``act``: whether every ORCA constraint was met (diagnostics)."""

    def act(self, obs: Observation) -> np.ndarray:
        inp = _inputs(obs)
        self._check(inp)
        p = self.params
        B = inp.active.shape[0]
        out = np.zeros((B, 2))
        self.last_feasible = np.ones(B, bool)
        bias = np.full(B, math.radians(p.right_bias_deg))
        if p.jitter_deg > 0:
            bias += self.rng.uniform(-1.0, 1.0, B) * math.radians(p.jitter_deg)
        orca_batch(
            inp.lidar, self._cos, self._sin, inp.goal, inp.vel, inp.radius, inp.pref_speed,
            inp.node_p0, inp.node_p1, inp.node_r, inp.node_is_robot, inp.mask, inp.active,
            float(self.sim.lidar.max_range), float(self.sim.dt),
            float(p.time_horizon), float(min(p.min_horizon, p.time_horizon)),
            float(p.obstacle_horizon), float(p.neighbor_dist),
            int(p.max_neighbors), float(p.obstacle_dist), float(p.obstacle_spacing),
            int(p.max_obstacle_points),
            float(p.obstacle_radius), float(p.agent_filter_tol), float(p.safety_margin),
            float(p.robot_responsibility), float(p.human_responsibility),
            bias, math.radians(p.blocked_bias_deg), out, self.last_feasible,
        )  # fmt: skip
        out = look_before_moving(out, self.sim.lidar.fov_deg, p.blind_margin_deg, p.blind_speed)
        return _clip_speed(out, inp.pref_speed).astype(np.float32)


# -------------------------------------------------------------------------------------- registry

_REGISTRY: dict[str, type[Policy]] = {
    StraightToGoal.name: StraightToGoal,
    SocialForcePolicy.name: SocialForcePolicy,
    OrcaPolicy.name: OrcaPolicy,
}
BASELINE_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_baseline(name: str, sim: SimConfig) -> Policy:
    """The baseline called ``name`` (one of ``BASELINE_NAMES``) with default parameters."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown baseline {name!r}; valid names: {', '.join(BASELINE_NAMES)}") from None
    return cls(sim)


__all__ = [
    "BASELINE_NAMES",
    "OrcaParams",
    "OrcaPolicy",
    "SocialForceParams",
    "SocialForcePolicy",
    "StraightToGoal",
    "look_before_moving",
    "make_baseline",
    "preferred_velocity",
]
