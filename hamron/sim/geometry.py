"""Plane geometry shared by the compiled kernels and the Python code around them.

The functions are numba-compiled, so the kernels call them inline and Python callers (scenario
validation, the editor's hit tests, the occupancy grid) get the same arithmetic.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, inline="always")
def norm(x, y):
    """|(x, y)|. Kernels use this, not math.hypot: hypot guards against an overflow they never
    meet, at a cost (docs/performance.md)."""
    return math.sqrt(x * x + y * y)


@nb.njit(cache=True)
def point_segment_distance(px, py, ax, ay, bx, by):
    """Distance (m) from the point (px, py) to the segment (ax, ay)-(bx, by)."""
    ux, uy = bx - ax, by - ay
    L = ux * ux + uy * uy
    t = 0.0 if L <= 0.0 else ((px - ax) * ux + (py - ay) * uy) / L
    t = min(1.0, max(0.0, t))
    dx, dy = px - ax - t * ux, py - ay - t * uy
    return math.sqrt(dx * dx + dy * dy)


@nb.njit(cache=True)
def _points_segment_distance(points, seg, out):
    for i in range(points.shape[0]):
        out[i] = point_segment_distance(points[i, 0], points[i, 1], seg[0], seg[1], seg[2], seg[3])


def points_segment_distance(points: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distances from points ``[..., 2]`` to one segment ``[4]`` (x1, y1, x2, y2): ``[...]``."""
    points = np.asarray(points, np.float64)
    flat = np.ascontiguousarray(points.reshape(-1, 2))
    out = np.empty(flat.shape[0])
    _points_segment_distance(flat, np.asarray(seg, np.float64), out)
    return out.reshape(points.shape[:-1])
