"""One colour palette for every drawing of a world: the sandbox's scene, training recordings
(Rerun) and ``hamron scenario show`` (matplotlib). RGB, 0-255."""

from __future__ import annotations

import numpy as np

ROBOT = (215, 70, 0)
OTHER_ROBOT = (225, 60, 160)
HUMAN = (35, 95, 200)
OBSTACLE = (100, 100, 105)
WALL = (70, 70, 70)
GROUND = (238, 236, 230)
GRID = (205, 205, 200)
HEADING = (40, 40, 40)  # a robot's heading mark
ROBOT_TRAIL = (250, 190, 130)
HUMAN_TRAIL = (150, 175, 205)
ARRIVED = (89, 161, 79)
COLLIDED = (225, 87, 89)
TIMED_OUT = (160, 160, 160)
RAY_HIT = (214, 39, 40)
RAY_MISS = (250, 200, 150)
FOV1 = (242, 142, 43)
FOV2 = (90, 110, 200)
EDGE_LOW = (235, 165, 0)  # weak attention: amber
EDGE_HIGH = (150, 0, 40)  # strong attention: dark crimson
EDGE_DROPPED = (150, 150, 150)
REWARD_TERMS = ("#d62728", "#2ca02c", "#1f77b4", "#9467bd")  # plots of hamron.sim.simulator.REWARD_TERMS, in order
TRAINING_RATES = ("#59a14f", "#e15759")  # plots of the success and collision rates (ARRIVED, COLLIDED)


def edge_color(weight: np.ndarray) -> np.ndarray:
    """Attention weights ``[...]`` (clipped to [0, 1]) -> RGB ``[..., 3]`` float, from
    :data:`EDGE_LOW` at 0 to :data:`EDGE_HIGH` at 1."""
    w = np.clip(np.asarray(weight, np.float64), 0.0, 1.0)[..., None]
    low, high = np.asarray(EDGE_LOW, np.float64), np.asarray(EDGE_HIGH, np.float64)
    return low + (high - low) * w


def rgb01(color: tuple[int, int, int]) -> tuple[float, float, float]:
    """An RGB colour as matplotlib takes it (0-1)."""
    return tuple(c / 255 for c in color)
