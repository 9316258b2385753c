"""Occupancy grid: rasterise obstacles and walls (and optionally humans) for costmap users."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hamron.sim.geometry import points_segment_distance


@dataclass
class OccupancyGrid:
    occupied: np.ndarray  # [ny, nx] bool; row 0 is the bottom (y = origin_y)
    resolution: float  # cell side (m)
    origin: tuple[float, float]  # world position of the lower-left corner of cell (0, 0)

    def cell_centres(self) -> np.ndarray:
        ny, nx = self.occupied.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        return np.stack(np.meshgrid(xs, ys), -1)  # [ny, nx, 2]

    def world_to_cell(self, p: np.ndarray) -> np.ndarray:
        """World points [..., 2] -> integer (row, col) [..., 2]."""
        q = np.floor((np.asarray(p) - np.array(self.origin)) / self.resolution).astype(int)
        return q[..., ::-1]


def occupancy_grid(
    arena_size: float,
    obstacles: np.ndarray,
    walls: np.ndarray,
    resolution: float = 0.05,
    humans: np.ndarray | None = None,
) -> OccupancyGrid:
    """Grid over the arena [-size/2, size/2]^2.

    obstacles [O, 3] circles (x, y, r); walls [W, 4] segments; humans [H, 3] circles or None.
    A cell is occupied when it overlaps a circle (exact: the closest point of the square cell to
    the centre is inside the circle) or when a segment passes within half a cell diagonal of its
    centre (conservative: thin walls always leave a connected line of occupied cells).
    """
    if resolution <= 0:
        raise ValueError("resolution must be > 0")
    n = int(np.ceil(arena_size / resolution))
    half = arena_size / 2
    grid = OccupancyGrid(np.zeros((n, n), bool), resolution, (-half, -half))
    centres = grid.cell_centres()  # [n, n, 2]
    circles = [np.asarray(obstacles, float).reshape(-1, 3)]
    if humans is not None:
        circles.append(np.asarray(humans, float).reshape(-1, 3))
    h = resolution / 2
    for c in np.concatenate(circles):
        closest = np.clip(c[:2], centres - h, centres + h)
        grid.occupied |= np.linalg.norm(closest - c[:2], axis=-1) <= c[2]
    for w in np.asarray(walls, float).reshape(-1, 4):
        grid.occupied |= points_segment_distance(centres, w) <= h * np.sqrt(2)
    return grid
