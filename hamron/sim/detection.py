"""Detection (FoV2): each robot's interaction graph, and the terms computed from it.

For every robot i and every other entity j (robots first, then humans) the kernel decides
whether j is detected (active, centre within range, bearing within FoV2/2 of the yaw), estimates
j's velocity from two consecutive detections (not from the simulator's true velocity; zero when
j was not seen at the previous step), predicts ``horizon`` steps with a constant-velocity model,
and writes the node features in robot i's frame. The same pass gives the paper's prediction
penalty r_pred (eq. 2) and the two intrusion flags of the metrics (``hamron.sim.metrics``):
``intruding`` (within the intrusion distance of any human, seen or not) and ``intruding_pred``
(inside the k-th predicted disc of a detected human for some k = 1..horizon: the test r_pred
makes, humans only).

The kernel takes named bundles (``DetectionRobots``, ``DetectionHumans``, ``Tracks``,
``DetectionParams``, ``Detections``; ``hamron.sim.bundle``) and runs as serial/parallel twins
(``hamron.sim.parallel``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from hamron.sim.bundle import bundle
from hamron.sim.observation import NODE_RADIUS, NODE_TRAJ_START
from hamron.sim.parallel import Twins


@bundle
class DetectionRobots(NamedTuple):
    """The observers, also seen by each other (float64 unless noted)."""

    pos: np.ndarray  # [E, R, 2] (m)
    vel: np.ndarray  # [E, R, 2] (m/s), the ego node's own velocity
    yaw: np.ndarray  # [E, R] (rad)
    radius: np.ndarray  # [E, R] (m)
    active: np.ndarray  # [E, R] bool: in the world


@bundle
class DetectionHumans(NamedTuple):
    pos: np.ndarray  # [E, H, 2] (m)
    radius: np.ndarray  # [E, H] (m)


@bundle
class Tracks(NamedTuple):
    """What each robot saw at the previous step (read, then updated in place)."""

    seen_pos: np.ndarray  # [E, R, N, 2] world positions at the previous detection
    seen: np.ndarray  # [E, R, N] bool: node detected at the previous step


@bundle
class DetectionParams(NamedTuple):
    dt: float  # time step (s): velocity estimate and prediction step
    fov: float  # FoV2 (rad)
    max_range: float  # detection range (m)
    horizon: int  # predicted steps
    r_collision: float  # r_c (negative), the prediction penalty's scale
    intrusion_distance: float  # gap to a human below which a robot intrudes (m)


@bundle
class Detections(NamedTuple):
    """The outputs, written fully."""

    nodes: np.ndarray  # [E, R, N, F] float32 node features
    mask: np.ndarray  # [E, R, N] bool visibility mask
    r_pred: np.ndarray  # [E, R] prediction penalty (eq. 2)
    intruding: np.ndarray  # [E, R] bool: within intrusion distance of a human
    intruding_pred: np.ndarray  # [E, R] bool: inside a detected human's k-th predicted disc, k >= 1


@nb.njit(cache=True)
def _detect_env(e, robots, humans, tracks, params, out):
    """Environment e; the bundles come as plain tuples (``hamron.sim.bundle``)."""
    robots, humans, tracks = DetectionRobots(*robots), DetectionHumans(*humans), Tracks(*tracks)
    params, out = DetectionParams(*params), Detections(*out)
    robot_pos, robot_vel, robot_yaw = robots.pos, robots.vel, robots.yaw
    robot_radius, robot_active = robots.radius, robots.active
    human_pos, human_radius = humans.pos, humans.radius
    seen_pos, seen = tracks.seen_pos, tracks.seen
    dt, fov, det_range, horizon = params.dt, params.fov, params.max_range, params.horizon
    r_collision, intrusion_distance = params.r_collision, params.intrusion_distance
    nodes_out, mask_out, r_pred_out, intrusion_out = out.nodes, out.mask, out.r_pred, out.intruding
    intrusion_pred_out = out.intruding_pred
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
        intrusion_pred_out[e, i] = False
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
                        if kind == 2:  # CrowdNav++'s intrusion: a human's predicted disc only
                            intrusion_pred_out[e, i] = True
                seen_pos[e, i, n, 0] = qx
                seen_pos[e, i, n, 1] = qy
            seen[e, i, n] = visible
            n += 1
        r_pred_out[e, i] = best


@nb.njit(cache=True)
def _detect_serial(robots, humans, tracks, params, out):
    num_envs = Detections(*out).r_pred.shape[0]
    for e in range(num_envs):
        _detect_env(e, robots, humans, tracks, params, out)


@nb.njit(cache=True, parallel=True)
def _detect_parallel(robots, humans, tracks, params, out):
    num_envs = Detections(*out).r_pred.shape[0]
    for e in nb.prange(num_envs):
        _detect_env(e, robots, humans, tracks, params, out)


DETECT_TWINS = Twins(_detect_serial, _detect_parallel)


def detect(
    robots: DetectionRobots, humans: DetectionHumans, tracks: Tracks, params: DetectionParams, out: Detections
) -> None:
    """Fill the interaction graph of every robot (see the module docstring) into ``out``, and
    update ``tracks``, in place. Each bundle may be an instance or its ``pack``."""
    out = tuple(out)
    kernel = DETECT_TWINS.pick(len(out[0]))  # out[0]: the nodes, [E, R, N, F]
    kernel(tuple(robots), tuple(humans), tuple(tracks), tuple(params), out)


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
