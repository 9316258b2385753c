"""Polygon obstacles and the static world as shapely geometry: the geometry outside the kernels.

The compiled kernels see a polygon obstacle as its edges, rows of the segment array that walls
fill first (:mod:`hamron.sim.geometry`, ``Simulator.polygon_offsets``). The Python code around
them (scenario validation, the occupancy grid, drawing, the editor's hit tests) uses shapely
(GEOS) instead of hand-written distance code: its predicates are exact and well tested, and its
vectorised functions are fast enough for anything that runs once per edit or per reset. Rings
are counter-clockwise, listed without repeating the first vertex.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

MIN_AREA = 1e-6  # m^2: a polygon with less area is degenerate


def box_vertices(center: Sequence[float], size: Sequence[float], yaw: float) -> np.ndarray:
    """The 4 corners ``[4, 2]`` of a ``size = (w, h)`` box centred at ``center`` and turned by
    ``yaw`` (rad), counter-clockwise from its own corner (-w/2, -h/2), as ``spawn.box_edges``."""
    w, h = float(size[0]), float(size[1])
    local = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center, np.float64)


def box_from_vertices(vertices: np.ndarray) -> tuple[tuple[float, float], tuple[float, float], float]:
    """(center, size, yaw) of a box from its corners as :func:`box_vertices` lists them."""
    v = np.asarray(vertices, np.float64)
    u, w = v[1] - v[0], v[2] - v[1]
    centre = v.mean(0)
    return (float(centre[0]), float(centre[1])), (float(np.hypot(*u)), float(np.hypot(*w))), float(math.atan2(u[1], u[0]))


def signed_area(vertices: np.ndarray) -> float:
    """Shoelace area (m^2) of the ring, > 0 when counter-clockwise."""
    x, y = np.asarray(vertices, np.float64).T
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def ring_ccw(vertices: np.ndarray) -> np.ndarray:
    """The ring ``[k, 2]`` counter-clockwise (reversed if it was clockwise), float64."""
    v = np.array(vertices, np.float64).reshape(-1, 2)
    return v if signed_area(v) >= 0 else v[::-1].copy()


def ring_edges(vertices: np.ndarray) -> np.ndarray:
    """The edges ``[k, 4]`` (x1, y1, x2, y2) of a ring ``[k, 2]``: vertex i to vertex i + 1, the
    last back to the first."""
    v = np.asarray(vertices, np.float64).reshape(-1, 2)
    return np.concatenate([v, np.roll(v, -1, axis=0)], 1)


def polygon_problem(vertices: Sequence[Sequence[float]], name: str = "polygon") -> str | None:
    """Why ``vertices`` (``[k, 2]``, either way round) are not a simple polygon with area, naming
    the vertex (``name[i]``) or the edges concerned; None if they are one."""
    v = np.asarray(vertices, np.float64).reshape(-1, 2)
    k = len(v)
    if k < 3:
        return f"a polygon needs at least 3 vertices, got {k}"
    for i in range(k):
        if np.array_equal(v[i], v[i - 1]):
            if i == 0:
                return f"the last vertex {name}[{k - 1}] repeats the first: list each corner once (the ring closes itself)"
            return f"{name}[{i}] {_pt(v[i])} repeats {name}[{i - 1}]"
    poly = shapely.Polygon(v)
    if shapely.is_valid(poly) and poly.area >= MIN_AREA:
        return None
    if shapely.MultiPoint(v).convex_hull.area < MIN_AREA:
        return f"the polygon has zero area (below {MIN_AREA} m^2: its vertices are on one line)"
    edges = [shapely.LineString([v[i], v[(i + 1) % k]]) for i in range(k)]

    def edge(i: int) -> str:
        return f"edge {name}[{i}]-{name}[{(i + 1) % k}]"

    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # adjacent through the closing vertex
            if edges[i].intersects(edges[j]):
                at = edges[i].intersection(edges[j]).representative_point()
                return f"the polygon crosses itself: {edge(i)} meets {edge(j)} at {_pt((at.x, at.y))}"
    for i in range(k):
        j = (i + 1) % k
        if edges[i].intersection(edges[j]).length > 0:
            return f"the polygon folds back on itself at {name}[{j}] {_pt(v[j])} ({edge(i)} and {edge(j)} overlap)"
    if poly.area < MIN_AREA:
        return f"the polygon has zero area (below {MIN_AREA} m^2)"
    return f"not a simple polygon ({shapely.is_valid_reason(poly)})"


def _pt(p) -> str:
    return f"({float(p[0]):.3g}, {float(p[1]):.3g})"


def segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances ``[..., S]`` from points ``[..., 2]`` to segments ``[S, 4]`` (x1, y1, x2, y2)."""
    points = np.asarray(points, np.float64)
    lines = shapely.linestrings(np.asarray(segments, np.float64).reshape(-1, 2, 2))
    return shapely.distance(np.asarray(shapely.points(points))[..., None], lines)


def polygon_distances(points: np.ndarray, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """Distances ``[..., G]`` from points ``[..., 2]`` to polygons (rings ``[k, 2]``): 0 inside."""
    points = np.asarray(points, np.float64)
    geoms = np.array([shapely.Polygon(p) for p in polygons], dtype=object)
    return shapely.distance(np.asarray(shapely.points(points))[..., None], geoms)


@dataclass(frozen=True)
class StaticMap:
    """A world's static parts as shapely geometry (world frame, m), for planners and drawing."""

    arena: shapely.Polygon  # the arena's square
    walls: np.ndarray  # [W] shapely LineString: the 4 borders first, then the scenario's walls
    circles: np.ndarray  # [O, 3] circular obstacles (x, y, r), kept exact rather than as polygons
    polygons: np.ndarray  # [G] shapely Polygon obstacles (counter-clockwise exteriors)

    @classmethod
    def from_arrays(cls, half: float, walls: np.ndarray, circles: np.ndarray, polygons: Sequence[np.ndarray]) -> StaticMap:
        """From walls ``[W, 4]``, circles ``[O, 3]`` and polygon rings ``[k, 2]``."""
        polys = np.empty(len(polygons), dtype=object)
        polys[:] = [shapely.Polygon(ring_ccw(p)) for p in polygons]
        return cls(
            arena=shapely.box(-half, -half, half, half),
            walls=shapely.linestrings(np.asarray(walls, np.float64).reshape(-1, 2, 2)),
            circles=np.asarray(circles, np.float64).reshape(-1, 3),
            polygons=polys,
        )

    def obstacles(self, quad_segs: int = 16) -> shapely.Geometry:
        """Every obstacle as one area: the polygons and the circles (as ``4 * quad_segs``-gons)."""
        discs = shapely.buffer(shapely.points(self.circles[:, :2]), self.circles[:, 2], quad_segs=quad_segs)
        return shapely.union_all(np.concatenate([self.polygons, discs]))

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance ``[...]`` from points ``[..., 2]`` to the nearest wall or obstacle surface: 0
        inside a polygon, negative inside a circle; inf in an empty world."""
        points = np.asarray(points, np.float64)
        best = np.full(points.shape[:-1], np.inf)
        pts = np.asarray(shapely.points(points))[..., None]
        for geoms in (self.walls, self.polygons):
            if len(geoms):
                best = np.minimum(best, shapely.distance(pts, geoms).min(-1))
        if len(self.circles):
            d = np.linalg.norm(points[..., None, :] - self.circles[:, :2], axis=-1) - self.circles[:, 2]
            best = np.minimum(best, d.min(-1))
        return best
