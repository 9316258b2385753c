"""Detection (FoV2): each robot's interaction graph, and the terms computed from it.

For every robot i and every other entity j (robots first, then humans) the kernel decides
whether j is detected (active, centre within range, bearing within FoV2/2 of the yaw), estimates
j's velocity from two consecutive detections (not from the simulator's true velocity; zero when
j was not seen at the previous step), predicts ``horizon`` steps with a constant-velocity model,
and writes the node features in robot i's frame. The same pass gives the paper's prediction
penalty r_pred (eq. 2) and the intrusion flag used by the metrics.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from hamron.sim.observation import NODE_RADIUS, NODE_TRAJ_START


@nb.njit(cache=True)
def _detect_env(
    e,
    robot_pos,  # [E, R, 2]
    robot_vel,  # [E, R, 2]
    robot_yaw,  # [E, R]
    robot_radius,  # [E, R]
    robot_active,  # [E, R]
    human_pos,  # [E, H, 2]
    human_radius,  # [E, H]
    seen_pos,  # [E, R, N, 2] in/out: world positions at the previous detection
    seen,  # [E, R, N] in/out
    dt,
    fov,  # rad
    det_range,
    horizon,
    r_collision,  # r_c (negative)
    intrusion_distance,
    nodes_out,  # [E, R, N, F] float32
    mask_out,  # [E, R, N] bool
    r_pred_out,  # [E, R]
    intrusion_out,  # [E, R] bool
):
    R = robot_pos.shape[1]
    H = human_pos.shape[1]
    half_fov = 0.5 * fov
    full_circle = fov >= 2.0 * math.pi - 1e-9
    range2 = det_range * det_range  # squared comparisons: no square roots in the inner loop
    for i in range(R):
        nodes_out[e, i, :, :] = 0.0
        mask_out[e, i, :] = False
        r_pred_out[e, i] = 0.0
        intrusion_out[e, i] = False
        if not robot_active[e, i]:
            seen[e, i, :] = False
            continue
        px, py = robot_pos[e, i, 0], robot_pos[e, i, 1]
        c, s = math.cos(robot_yaw[e, i]), math.sin(robot_yaw[e, i])
        ri = robot_radius[e, i]
        # Ego node: own (known) velocity, predicted in its own frame.
        vx = c * robot_vel[e, i, 0] + s * robot_vel[e, i, 1]
        vy = -s * robot_vel[e, i, 0] + c * robot_vel[e, i, 1]
        nodes_out[e, i, 0, 0] = 1.0
        nodes_out[e, i, 0, NODE_RADIUS] = ri
        for k in range(horizon + 1):
            nodes_out[e, i, 0, NODE_TRAJ_START + 2 * k] = vx * k * dt
            nodes_out[e, i, 0, NODE_TRAJ_START + 2 * k + 1] = vy * k * dt
        mask_out[e, i, 0] = True
        best = 0.0
        n = 1
        for j in range(R + H):
            if j < R:
                if j == i:
                    continue
                ok = robot_active[e, j]
                qx, qy, rj = robot_pos[e, j, 0], robot_pos[e, j, 1], robot_radius[e, j]
                kind = 1
            else:
                ok = True
                h = j - R
                qx, qy, rj = human_pos[e, h, 0], human_pos[e, h, 1], human_radius[e, h]
                kind = 2
                # Intrusion is ground truth (every human, whatever the sensor sees).
                reach = ri + rj + intrusion_distance
                if (qx - px) ** 2 + (qy - py) ** 2 < reach * reach:
                    intrusion_out[e, i] = True
            dx, dy = qx - px, qy - py
            visible = ok and dx * dx + dy * dy <= range2
            if visible and not full_circle:
                bearing = math.atan2(-s * dx + c * dy, c * dx + s * dy)
                visible = abs(bearing) <= half_fov
            if visible:
                wvx, wvy = 0.0, 0.0
                if seen[e, i, n]:
                    wvx = (qx - seen_pos[e, i, n, 0]) / dt
                    wvy = (qy - seen_pos[e, i, n, 1]) / dt
                mask_out[e, i, n] = True
                nodes_out[e, i, n, kind] = 1.0
                nodes_out[e, i, n, NODE_RADIUS] = rj
                contact2 = (ri + rj) * (ri + rj)
                for k in range(horizon + 1):
                    wx = dx + wvx * k * dt
                    wy = dy + wvy * k * dt
                    lx = c * wx + s * wy
                    ly = -s * wx + c * wy
                    nodes_out[e, i, n, NODE_TRAJ_START + 2 * k] = lx
                    nodes_out[e, i, n, NODE_TRAJ_START + 2 * k + 1] = ly
                    # r_pred: the robot (at the frame origin) inside j's k-th predicted
                    # position; the nearest such k gives the strongest penalty r_c / 2^k.
                    if k >= 1 and lx * lx + ly * ly < contact2:
                        pen = r_collision / (2.0**k)
                        if pen < best:
                            best = pen
                seen_pos[e, i, n, 0] = qx
                seen_pos[e, i, n, 1] = qy
            seen[e, i, n] = visible
            n += 1
        r_pred_out[e, i] = best


@nb.njit(cache=True, parallel=True)
def _detect_parallel(*args):
    for e in nb.prange(args[0].shape[0]):
        _detect_env(e, *args)


@nb.njit(cache=True)
def _detect_serial(*args):
    for e in range(args[0].shape[0]):
        _detect_env(e, *args)


PARALLEL_MIN_ENVS = 8  # below this, thread start-up costs more than it saves


def detect(robot_pos, *args) -> None:
    """Fill the interaction graph of every robot (see the module docstring), in place.

    Inputs: robot_pos, robot_vel [E, R, 2], robot_yaw, robot_radius, robot_active [E, R],
    human_pos [E, H, 2], human_radius [E, H], seen_pos [E, R, N, 2] and seen [E, R, N]
    (the tracks, updated), dt, fov (rad), range, horizon, r_c, intrusion distance. Outputs:
    nodes [E, R, N, F] float32, mask [E, R, N], r_pred [E, R], intruding [E, R].
    """
    kernel = _detect_parallel if robot_pos.shape[0] >= PARALLEL_MIN_ENVS else _detect_serial
    kernel(robot_pos, *args)


def node_entity_table(num_robots: int, num_humans: int) -> np.ndarray:
    """For observer i, the entity behind node n: ``table [R, N] -> (kind, index)`` as two arrays.

    kind 0: ego robot, 1: another robot, 2: a human; index: that entity's index.
    """
    n = num_robots + num_humans
    kind = np.zeros((num_robots, n), dtype=np.int64)
    index = np.zeros((num_robots, n), dtype=np.int64)
    for i in range(num_robots):
        others = [j for j in range(num_robots) if j != i]
        kind[i, 0], index[i, 0] = 0, i
        for k, j in enumerate(others):
            kind[i, 1 + k], index[i, 1 + k] = 1, j
        for h in range(num_humans):
            kind[i, num_robots + h], index[i, num_robots + h] = 2, h
    return np.stack([kind, index])


def robot_node_index(num_robots: int) -> np.ndarray:
    """``[R_observer, R_target]`` node index of robot target in observer's graph (-1 for itself)."""
    idx = np.full((num_robots, num_robots), -1, dtype=np.int64)
    for i in range(num_robots):
        for j in range(num_robots):
            if j != i:
                idx[i, j] = 1 + j if j < i else j
    return idx


def node_positions(kind: np.ndarray, index: np.ndarray, robot_pos: np.ndarray, human_pos: np.ndarray) -> np.ndarray:
    """Where the entity behind each node is now: ``kind``/``index`` ``[...]`` (as from
    :func:`node_entity_table`), ``robot_pos [R, 2]``, ``human_pos [H, 2]`` -> ``[..., 2]``.

    Ego and robot nodes take the robot's position, human nodes the human's; the drawings of
    attention edges (training recordings, the sandbox) end their edges there.
    """
    is_human = kind == 2
    out = np.empty((*kind.shape, 2))
    out[~is_human] = robot_pos[index[~is_human]]
    out[is_human] = human_pos[index[is_human]]
    return out
