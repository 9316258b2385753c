"""Plane geometry for the compiled kernels (numba): distances, and polygons given as edges.

Python code outside the kernels (scenario validation, the editor's hit tests, the occupancy
grid) uses shapely instead (:mod:`hamron.sim.shapes`). A polygon obstacle reaches the kernels as
its edges, rows ``[lo, hi)`` of a segment array ``[S, 4]`` (x1, y1, x2, y2), in ring order (the
last edge ends where the first begins).
"""

from __future__ import annotations

import math

import numba as nb


@nb.njit(cache=True, nogil=True, inline="always")
def norm(x, y):
    """|(x, y)|. Kernels use this, not math.hypot: hypot guards against an overflow they never
    meet, at a cost (docs/performance.md)."""
    return math.sqrt(x * x + y * y)


@nb.njit(cache=True, nogil=True, inline="always")
def closest_param(px, py, ax, ay, ux, uy):
    """t in [0, 1] of the point a + t u of the segment from a along u closest to (px, py)."""
    L = ux * ux + uy * uy
    t = 0.0 if L <= 0.0 else ((px - ax) * ux + (py - ay) * uy) / L
    return min(1.0, max(0.0, t))


@nb.njit(cache=True)
def point_segment_distance(px, py, ax, ay, bx, by):
    """Distance (m) from the point (px, py) to the segment (ax, ay)-(bx, by)."""
    ux, uy = bx - ax, by - ay
    t = closest_param(px, py, ax, ay, ux, uy)
    dx, dy = px - ax - t * ux, py - ay - t * uy
    return math.sqrt(dx * dx + dy * dy)


@nb.njit(cache=True)
def segment_segment_distance(ax, ay, bx, by, cx, cy, dx, dy):
    """Distance (m) between the segments (ax, ay)-(bx, by) and (cx, cy)-(dx, dy): 0 if they
    cross, else the least distance from an end point of one to the other (where it is reached)."""
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)  # side of c from ab
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)  # side of d from ab
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)  # side of a from cd
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)  # side of b from cd
    if o1 * o2 < 0.0 and o3 * o4 < 0.0:
        return 0.0  # a proper crossing; touching and collinear cases give 0 below
    d = point_segment_distance(ax, ay, cx, cy, dx, dy)
    d = min(d, point_segment_distance(bx, by, cx, cy, dx, dy))
    d = min(d, point_segment_distance(cx, cy, ax, ay, bx, by))
    return min(d, point_segment_distance(dx, dy, ax, ay, bx, by))


@nb.njit(cache=True)
def point_in_polygon(px, py, edges, lo, hi):
    """True if (px, py) is inside the polygon whose edges are ``edges[lo:hi]`` ([S, 4] rows in
    ring order), by the crossing number (even-odd) rule; a point on the boundary may go either way."""
    inside = False
    for i in range(lo, hi):
        x1, y1, x2, y2 = edges[i, 0], edges[i, 1], edges[i, 2], edges[i, 3]
        if (y1 > py) != (y2 > py) and px < x1 + (py - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside
