"""The observation each robot receives: o = {LiDAR l, intrinsic state w, interaction graph G}.

Frames. The *robot frame* has its origin at the robot's centre, x along its yaw (forward) and
y to its left. The *world frame* is the arena's, origin at the arena centre.

Arrays carry any leading batch shape ``[...]``: ``[E, R]`` from the vector env, ``[B]`` once
flattened for a policy (B = E * R).

- ``lidar [..., n_rays]``: ranges (m), ray k at angle ``lidar_angles(cfg)[k]`` in the robot
  frame (counter-clockwise from -FoV1/2 to +FoV1/2); ``max_range`` where nothing is hit.
- ``state [..., STATE_DIM]``: the intrinsic state w, fields named by ``STATE_FIELDS``.
- ``nodes [..., N, NODE_DIM]``: the interaction graph's node features, fields named by
  ``NODE_FIELDS``; N = R + H. Node 0 is the ego robot, nodes 1..R-1 the other robots in index
  order (skipping the ego), nodes R..R+H-1 the humans. Hidden nodes are all zeros.
- ``mask [..., N]``: the visibility mask M (True: detected inside FoV2; node 0 True for an
  active robot).
- ``active [...]``: the robot is in the world (False once removed in 'remove' mode).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

STATE_FIELDS = (
    "goal_x",  # goal relative to the robot, robot frame (m)
    "goal_y",
    "goal_dist",  # distance to goal (m)
    "vel_x",  # current velocity, robot frame (m/s)
    "vel_y",
    "pos_x",  # position, world frame (m)
    "pos_y",
    "yaw_cos",  # yaw, world frame
    "yaw_sin",
    "radius",  # body radius (m)
    "pref_speed",  # preferred speed (m/s)
)
STATE_DIM = len(STATE_FIELDS)
S = {name: i for i, name in enumerate(STATE_FIELDS)}  # state column by name

NODE_TYPES = ("ego", "robot", "human")
# Node features: one-hot type, radius, then the observed position and `horizon` predicted ones,
# all in the ego robot's frame: [is_ego, is_robot, is_human, radius, p0x, p0y, p1x, p1y, ...].
NODE_RADIUS = 3
NODE_TRAJ_START = 4


def node_dim(horizon: int) -> int:
    """Width of a node feature vector for a prediction horizon (5 in the paper -> 16)."""
    return NODE_TRAJ_START + 2 * (horizon + 1)


def node_trajectory(nodes: np.ndarray) -> np.ndarray:
    """View node features as trajectories: [..., N, F] -> [..., N, horizon+1, 2] (robot frame)."""
    traj = nodes[..., NODE_TRAJ_START:]
    return traj.reshape(*traj.shape[:-1], traj.shape[-1] // 2, 2)


def lidar_angles(fov_deg: float, num_rays: int) -> np.ndarray:
    """Ray angles in the robot frame (rad), centred bins: [-fov/2 + (k + 1/2) fov/n]."""
    fov = np.deg2rad(fov_deg)
    return -fov / 2 + (np.arange(num_rays) + 0.5) * fov / num_rays


@dataclass
class Observation:
    lidar: np.ndarray  # [..., n_rays] float32
    state: np.ndarray  # [..., STATE_DIM] float32
    nodes: np.ndarray  # [..., N, NODE_DIM] float32
    mask: np.ndarray  # [..., N] bool
    active: np.ndarray  # [...] bool

    def flat(self) -> Observation:
        """Fold every leading batch dimension into one agent axis [B]."""
        return self.map(lambda a, nd: a.reshape(-1, *a.shape[nd:]))

    def index(self, idx) -> Observation:
        """Select along the leading batch axes (``obs.index(mask)``, ``obs.index(slice(...))``)."""
        return self.map(lambda a, nd: a[idx])

    def map(self, fn) -> Observation:
        nd = self.active.ndim
        return Observation(**{f.name: fn(getattr(self, f.name), nd) for f in fields(self)})

    def copy(self) -> Observation:
        return self.map(lambda a, nd: a.copy())
