"""Occupancy grid: rasterise obstacles, polygons and walls (and optionally humans) for costmap users.

The tests are shapely's (GEOS) on the grid's cells, through an STR tree so that each shape only
meets the cells near it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from hamron.sim.shapes import ring_ccw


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
    polygons: Sequence[np.ndarray] = (),
) -> OccupancyGrid:
    """Grid over the arena [-size/2, size/2]^2.

    obstacles [O, 3] circles (x, y, r); walls [W, 4] segments; humans [H, 3] circles or None;
    polygons: rings [k, 2] (``Simulator.polygons(state, env)``, ``Scenario.polygon_vertices()``).
    A cell is occupied when it overlaps a circle (exact: the closest point of the square cell to
    the centre is inside the circle), when a polygon covers part of its area (a cell that only
    touches a polygon's boundary is free), or when a segment passes within half a cell diagonal
    of its centre (conservative: thin walls always leave a connected line of occupied cells).
    """
    if resolution <= 0:
        raise ValueError("resolution must be > 0")
    n = int(np.ceil(arena_size / resolution))
    half = arena_size / 2
    grid = OccupancyGrid(np.zeros((n, n), bool), resolution, (-half, -half))
    centres = grid.cell_centres().reshape(-1, 2)  # [n * n, 2]
    h = resolution / 2
    cells = shapely.box(centres[:, 0] - h, centres[:, 1] - h, centres[:, 0] + h, centres[:, 1] + h)
    occupied = grid.occupied.reshape(-1)
    circles = [np.asarray(obstacles, float).reshape(-1, 3)]
    if humans is not None:
        circles.append(np.asarray(humans, float).reshape(-1, 3))
    circles = np.concatenate(circles)
    tree = shapely.STRtree(cells)
    for c in circles:
        occupied[tree.query(shapely.Point(c[:2]), predicate="dwithin", distance=c[2])] = True
    if len(polygons):
        areas = [shapely.Polygon(ring_ccw(p)) for p in polygons]
        _, hit = tree.query(areas, predicate="intersects")
        hit = np.unique(hit)
        occupied[hit[~shapely.touches(cells[hit], shapely.union_all(areas))]] = True
    lines = shapely.linestrings(np.asarray(walls, float).reshape(-1, 2, 2))
    if len(lines):
        _, hit = shapely.STRtree(shapely.points(centres)).query(lines, predicate="dwithin", distance=h * np.sqrt(2))
        occupied[hit] = True
    return grid
