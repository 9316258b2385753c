"""Robot kinematics and per-step bookkeeping, compiled: one pass per environment.

``robot_velocity`` turns robot-frame actions into clipped world velocities; ``advance`` applies
the step once collisions are known: goal reaching along the path, contact stops, yaw, the
potential reward (eq. 3), outcomes and episode counters. ``intrinsic_state`` builds w.
"""

from __future__ import annotations

import math

import numba as nb

from hamron.sim.collision import circle_toi
from hamron.sim.collision import norm as _norm
from hamron.sim.state import (
    COLLISION_HUMAN,
    COLLISION_OBSTACLE,
    COLLISION_ROBOT,
    COLLISION_WALL,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)

PARALLEL_MIN_ENVS = 8  # below this, numba's thread launch costs more than it saves


def dispatch(serial, parallel, num_envs: int, *args) -> None:
    (parallel if num_envs >= PARALLEL_MIN_ENVS else serial)(*args)


@nb.njit(cache=True)
def _velocity_env(e, act, yaw, speed, active, out_v):
    for i in range(act.shape[1]):
        ax, ay = act[e, i, 0], act[e, i, 1]
        n = _norm(ax, ay)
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


def robot_velocity(act, yaw, speed, active, out_v) -> None:
    """act [E, R, 2] robot frame -> out_v [E, R, 2] world frame, norm clipped to speed [E, R];
    zero for inactive robots."""
    dispatch(_velocity_serial, _velocity_parallel, act.shape[0], act, yaw, speed, active, out_v)


@nb.njit(cache=True)
def _advance_env(e, v, toi, hit, n_obst, n_hum, n_circ, dt, max_steps, pos, vel, yaw, goal, radius,
                 active, goal_dist, ep_steps, ep_length, ep_intrusions, intruding, t,
                 success, collided, truncated, outcome, potential):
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
            else:
                outcome[e, i] = COLLISION_WALL
        pos[e, i, 0] += frac * dx
        pos[e, i, 1] += frac * dy
        ep_length[e, i] += frac * _norm(dx, dy)
        vel[e, i, 0], vel[e, i, 1] = v[e, i, 0], v[e, i, 1]
        if dx * dx + dy * dy > 1e-12:  # yaw follows the velocity
            yaw[e, i] = math.atan2(dy, dx)
        d = _norm(goal[e, i, 0] - pos[e, i, 0], goal[e, i, 1] - pos[e, i, 1])
        if not (success[e, i] or collided[e, i]):
            potential[e, i] = goal_dist[e, i] - d  # eq. 3: progress towards the goal
            if t[e] >= max_steps:
                truncated[e, i] = True
                outcome[e, i] = TIMEOUT
        goal_dist[e, i] = d
        if intruding[e, i]:
            ep_intrusions[e, i] += 1
        ep_steps[e, i] += 1


@nb.njit(cache=True)
def _advance_serial(*args):
    for e in range(args[0].shape[0]):
        _advance_env(e, *args)


@nb.njit(cache=True, parallel=True)
def _advance_parallel(*args):
    for e in nb.prange(args[0].shape[0]):
        _advance_env(e, *args)


def advance(*args) -> None:
    """Apply one step in place. Args (see ``_advance_env``): v, toi, hit [E, R], counts of
    obstacles, humans and circles, dt, max_steps, then the state arrays (pos, vel, yaw, goal,
    radius, active, goal_dist, ep_steps, ep_length, ep_intrusions, intruding, t) and the outputs
    success, collided, truncated, outcome, potential [E, R]."""
    dispatch(_advance_serial, _advance_parallel, args[0].shape[0], *args)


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
            out[e, i, 2] = _norm(gx, gy)
            out[e, i, 3] = c * vx + s * vy
            out[e, i, 4] = -s * vx + c * vy
            out[e, i, 5] = pos[e, i, 0]
            out[e, i, 6] = pos[e, i, 1]
            out[e, i, 7] = c
            out[e, i, 8] = s
            out[e, i, 9] = radius[e, i]
            out[e, i, 10] = speed[e, i]
