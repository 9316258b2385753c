"""Robot kinematics and per-step bookkeeping, compiled: one pass per environment.

``robot_velocity`` turns robot-frame actions into clipped world velocities; ``advance`` applies
the step once collisions are known: goal reaching along the path, contact stops, yaw, the
potential reward (eq. 3), outcomes and episode counters. ``intrinsic_state`` builds w. The
batched kernels run as serial/parallel twins (``hamron.sim.parallel``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from hamron.sim.bundle import bundle
from hamron.sim.collision import circle_toi
from hamron.sim.geometry import norm
from hamron.sim.parallel import Twins
from hamron.sim.state import (
    COLLISION_HUMAN,
    COLLISION_OBSTACLE,
    COLLISION_ROBOT,
    COLLISION_WALL,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)


@bundle
class Motion(NamedTuple):
    """What the robots do this step, before it is applied."""

    velocity: np.ndarray  # [E, R, 2] world-frame velocity command (from robot_velocity) (m/s)
    toi: np.ndarray  # [E, R] time of first contact over the step, inf for none (swept_toi)
    hit: np.ndarray  # [E, R] int64 body touched first (swept_toi's index), -1 for none


@bundle
class AdvanceParams(NamedTuple):
    n_obstacles: int  # circle bodies [0, n_obstacles) are obstacles,
    n_humans: int  # then humans,
    n_circles: int  # then robots up to n_circles; a hit index past them is a segment:
    n_walls: int  # n_walls walls, then polygon edges (an obstacle collision)
    dt: float  # time step (s)
    max_steps: int  # episode length (steps)


@bundle
class AdvanceState(NamedTuple):
    """The state ``advance`` updates in place (float64 unless noted)."""

    t: np.ndarray  # [E] int64 steps since the episode began
    pos: np.ndarray  # [E, R, 2] (m)
    vel: np.ndarray  # [E, R, 2] (m/s)
    yaw: np.ndarray  # [E, R] (rad)
    goal: np.ndarray  # [E, R, 2] (m), read only
    radius: np.ndarray  # [E, R] (m), read only
    active: np.ndarray  # [E, R] bool, read only: robots in the world at the start of the step
    goal_dist: np.ndarray  # [E, R] (m)
    ep_steps: np.ndarray  # [E, R] int64
    ep_length: np.ndarray  # [E, R] (m)
    ep_intrusions: np.ndarray  # [E, R] int64
    intruding: np.ndarray  # [E, R] bool, read only
    ep_intrusions_pred: np.ndarray  # [E, R] int64
    intruding_pred: np.ndarray  # [E, R] bool, read only


@bundle
class Outcomes(NamedTuple):
    """What ``advance`` reports, written fully ([E, R])."""

    success: np.ndarray  # bool: reached the goal this step
    collided: np.ndarray  # bool: touched something this step
    truncated: np.ndarray  # bool: still running at max_steps
    outcome: np.ndarray  # int8 outcome code (hamron.sim.state), RUNNING if none
    potential: np.ndarray  # eq. 3: progress towards the goal (m)


@nb.njit(cache=True)
def _velocity_env(e, act, yaw, speed, active, out_v):
    for i in range(act.shape[1]):
        ax, ay = act[e, i, 0], act[e, i, 1]
        n = norm(ax, ay)
        scale = 0.0
        if active[e, i]:
            scale = 1.0 if n <= speed[e, i] else speed[e, i] / n
        c, s = math.cos(yaw[e, i]), math.sin(yaw[e, i])
        out_v[e, i, 0] = scale * (c * ax - s * ay)
        out_v[e, i, 1] = scale * (s * ax + c * ay)


@nb.njit(cache=True)
def _velocity_serial(act, yaw, speed, active, out_v):
    for e in range(act.shape[0]):
        _velocity_env(e, act, yaw, speed, active, out_v)


@nb.njit(cache=True, parallel=True)
def _velocity_parallel(act, yaw, speed, active, out_v):
    for e in nb.prange(act.shape[0]):
        _velocity_env(e, act, yaw, speed, active, out_v)


VELOCITY_TWINS = Twins(_velocity_serial, _velocity_parallel)


def robot_velocity(act, yaw, speed, active, out_v) -> None:
    """act [E, R, 2] robot frame -> out_v [E, R, 2] world frame, norm clipped to speed [E, R];
    zero for inactive robots."""
    VELOCITY_TWINS.pick(act.shape[0])(act, yaw, speed, active, out_v)


@nb.njit(cache=True)
def _advance_env(e, motion, params, st, out):
    """Environment e; the bundles come as plain tuples (``hamron.sim.bundle``)."""
    motion, params, st, out = Motion(*motion), AdvanceParams(*params), AdvanceState(*st), Outcomes(*out)
    v, toi, hit = motion.velocity, motion.toi, motion.hit
    n_obst, n_hum, n_circ, n_walls = params.n_obstacles, params.n_humans, params.n_circles, params.n_walls
    dt, max_steps = params.dt, params.max_steps
    pos, vel, yaw, goal, radius, active = st.pos, st.vel, st.yaw, st.goal, st.radius, st.active
    goal_dist, ep_steps, ep_length = st.goal_dist, st.ep_steps, st.ep_length
    ep_intrusions, intruding, t = st.ep_intrusions, st.intruding, st.t
    ep_intrusions_pred, intruding_pred = st.ep_intrusions_pred, st.intruding_pred
    success, collided, truncated = out.success, out.collided, out.truncated
    outcome, potential = out.outcome, out.potential
    t[e] += 1
    for i in range(pos.shape[1]):
        success[e, i] = False
        collided[e, i] = False
        truncated[e, i] = False
        outcome[e, i] = RUNNING
        potential[e, i] = 0.0
        if not active[e, i]:
            vel[e, i, 0] = 0.0
            vel[e, i, 1] = 0.0
            continue
        dx, dy = v[e, i, 0] * dt, v[e, i, 1] * dt
        s_goal = circle_toi(pos[e, i, 0] - goal[e, i, 0], pos[e, i, 1] - goal[e, i, 1], dx, dy, radius[e, i])
        frac = 1.0
        if s_goal <= 1.0 and s_goal < toi[e, i]:  # reached the goal before any contact
            success[e, i] = True
            outcome[e, i] = SUCCESS
            frac = s_goal
        elif toi[e, i] <= 1.0:  # stop at the contact point
            collided[e, i] = True
            frac = toi[e, i]
            h = hit[e, i]
            if h < n_obst:
                outcome[e, i] = COLLISION_OBSTACLE
            elif h < n_obst + n_hum:
                outcome[e, i] = COLLISION_HUMAN
            elif h < n_circ:
                outcome[e, i] = COLLISION_ROBOT
            elif h < n_circ + n_walls:
                outcome[e, i] = COLLISION_WALL
            else:  # a polygon's edge
                outcome[e, i] = COLLISION_OBSTACLE
        pos[e, i, 0] += frac * dx
        pos[e, i, 1] += frac * dy
        ep_length[e, i] += frac * norm(dx, dy)
        vel[e, i, 0], vel[e, i, 1] = v[e, i, 0], v[e, i, 1]
        if dx * dx + dy * dy > 1e-12:  # yaw follows the velocity
            yaw[e, i] = math.atan2(dy, dx)
        d = norm(goal[e, i, 0] - pos[e, i, 0], goal[e, i, 1] - pos[e, i, 1])
        if not (success[e, i] or collided[e, i]):
            potential[e, i] = goal_dist[e, i] - d  # eq. 3: progress towards the goal
            if t[e] >= max_steps:
                truncated[e, i] = True
                outcome[e, i] = TIMEOUT
        goal_dist[e, i] = d
        if intruding[e, i]:  # both flags are of the state this step began from
            ep_intrusions[e, i] += 1
        if intruding_pred[e, i]:
            ep_intrusions_pred[e, i] += 1
        ep_steps[e, i] += 1


@nb.njit(cache=True)
def _advance_serial(motion, params, st, out):
    num_envs = AdvanceState(*st).t.shape[0]
    for e in range(num_envs):
        _advance_env(e, motion, params, st, out)


@nb.njit(cache=True, parallel=True)
def _advance_parallel(motion, params, st, out):
    num_envs = AdvanceState(*st).t.shape[0]
    for e in nb.prange(num_envs):
        _advance_env(e, motion, params, st, out)


ADVANCE_TWINS = Twins(_advance_serial, _advance_parallel)


def advance(motion: Motion, params: AdvanceParams, state: AdvanceState, out: Outcomes) -> None:
    """Apply one step in place: move the robots of ``state`` by ``motion``, stopping at goals
    and contacts; write ``out``. Each bundle may be an instance or its ``pack``."""
    state = tuple(state)
    kernel = ADVANCE_TWINS.pick(len(state[0]))  # state[0]: the clocks t, [E]
    kernel(tuple(motion), tuple(params), state, tuple(out))


@nb.njit(cache=True)
def intrinsic_state(pos, vel, yaw, goal, radius, speed, out):
    """w = [goal (robot frame), goal distance, velocity (robot frame), position (world),
    cos/sin yaw (world), radius, preferred speed] -> out [E, R, 11] (see STATE_FIELDS)."""
    for e in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            c, s = math.cos(yaw[e, i]), math.sin(yaw[e, i])
            gx, gy = goal[e, i, 0] - pos[e, i, 0], goal[e, i, 1] - pos[e, i, 1]
            vx, vy = vel[e, i, 0], vel[e, i, 1]
            out[e, i, 0] = c * gx + s * gy
            out[e, i, 1] = -s * gx + c * gy
            out[e, i, 2] = norm(gx, gy)
            out[e, i, 3] = c * vx + s * vy
            out[e, i, 4] = -s * vx + c * vy
            out[e, i, 5] = pos[e, i, 0]
            out[e, i, 6] = pos[e, i, 1]
            out[e, i, 7] = c
            out[e, i, 8] = s
            out[e, i, 9] = radius[e, i]
            out[e, i, 10] = speed[e, i]
