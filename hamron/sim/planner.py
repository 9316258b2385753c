"""Global waypoints: a path on the static map from each robot to its goal, and a point along it.

A local policy cannot find a door it cannot see; a navigation stack pairs it with a global
planner on the static map. Per environment reset (the map: walls, circles and polygons, never
humans or robots) and per robot start and goal:

1. ``blocked_grids``: cells of side ``resolution``, BLOCKED where the centre lies within
   ``radius + clearance`` of a wall or an obstacle (shapely: every static part buffered, then
   ``intersects_xy`` at the centres inside its bounding box), NEAR within a further ``comfort``
   of a BLOCKED cell (as a Euclidean distance transform of the grid measures it). The
   environments that reset together are planned in one batch: one shapely call grows every
   part of every map, one tests them all.
2. ``plan_path``: A* on that grid (8-connected, `pyastar2d`'s C++ search: about 0.02-0.3 ms on
   a 120 x 120 grid, where scipy's Dijkstra or scikit-fmm's fast marching fill the whole grid in
   1-2 ms and networkx's pure-Python A* takes about 25 ms; ``docs/design.md``, "Global
   waypoints"; a NEAR cell costs 4, so the path keeps to the middle of a passage), then
   pulled straight: a corner is kept only where the straight line past it would cross a cell
   worse than its ends' (a path pulled taut against the grown obstacles would graze their
   corners, and a robot steering at a waypoint ahead cuts corners). The path runs from the exact start to the exact goal; a start
   or goal inside the inflated margin is joined to its nearest free cell; a goal that cannot
   be reached gets the straight line.
3. ``follow_paths`` (compiled, every step): each robot's closest point on its path (searched in
   a window of arc length around its last one, so a path that doubles back past a wall is not
   short-cut), the *remaining path length* (the path beyond that point plus the robot's
   distance to it) and the *waypoint* (the point ``lookahead`` further along the path, the goal
   near the end). The potential reward (eq. 3) follows the remaining length, the observation's
   goal is the waypoint; a robot farther than ``replan_distance`` from its path gets a new one.
   With ``goal_in_sight`` the waypoint is the goal itself wherever the robot could drive
   straight to it without touching a wall or a polygon (``goals_in_sight``).

Paths are stored padded to ``MAX_PATH_POINTS`` corners (``Plans``); a longer one (only in
mazes) keeps an even subset of its corners.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import pyastar2d
import shapely
from numba import njit

from hamron.sim.geometry import closest_param, segment_segment_distance
from hamron.sim.shapes import StaticMap

__all__ = ["MAX_PATH_POINTS", "Plans", "blocked_grid", "blocked_grids", "follow_paths", "goals_in_sight", "path_length", "plan_path"]

MAX_PATH_POINTS = 64
_BACK = 1.0  # m of arc behind a robot's last closest point where the next one is searched
_QUAD_SEGS = 8  # a buffered circle is a 32-gon: its edge is within 0.5% of the radius


@dataclass
class Plans:
    """Every robot's path and where it stands on it; part of ``State`` when the planner is on."""

    grid: np.ndarray  # [E, n, n] uint8 ``blocked_grid``: cell (row y, column x) FREE, NEAR or BLOCKED
    path: np.ndarray  # [E, R, P, 2] corners of each robot's path (m, world frame), padded with the goal
    count: np.ndarray  # [E, R] int64 corners in use (>= 2)
    progress: np.ndarray  # [E, R] arc length of the robot's closest point on its path (m)
    remaining: np.ndarray  # [E, R] remaining path length (m)
    waypoint: np.ndarray  # [E, R, 2] the point lookahead metres along the path (m, world frame)

    def copy(self) -> Plans:
        return Plans(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def select(self, envs: np.ndarray) -> Plans:
        return Plans(**{f.name: getattr(self, f.name)[envs] for f in fields(self)})

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name).copy() for f in fields(self)}


def grid_size(arena_size: float, resolution: float) -> int:
    return int(math.ceil(arena_size / resolution - 1e-9))


FREE, NEAR, BLOCKED = 0, 1, 2  # planning grid cells: room to spare, within the comfort band, too close
NEAR_COST = 4.0  # A*'s cost of crossing a NEAR cell, against 1 for a FREE one


def _grown_parts(static_maps: Sequence[StaticMap], by: float) -> tuple[np.ndarray, np.ndarray]:
    """Every wall, polygon and circle of ``static_maps`` grown by ``by`` (m), each its own
    prepared area (shapely, vectorised over all maps at once), and the index of its map."""

    def owners(kind: str) -> np.ndarray:
        return np.repeat(np.arange(len(static_maps)), [len(getattr(m, kind)) for m in static_maps])

    walls = np.concatenate([m.walls for m in static_maps])
    polygons = np.concatenate([m.polygons for m in static_maps])
    circles = np.concatenate([m.circles for m in static_maps])
    parts = np.concatenate([
        shapely.buffer(walls, by, quad_segs=_QUAD_SEGS),
        shapely.buffer(polygons, by, quad_segs=_QUAD_SEGS),
        shapely.buffer(shapely.points(circles[:, :2]), circles[:, 2] + by, quad_segs=_QUAD_SEGS),
    ])  # fmt: skip
    owner = np.concatenate([owners("walls"), owners("polygons"), owners("circles")])
    keep = ~shapely.is_empty(parts)  # a zero-width growth of a line has no area
    shapely.prepare(parts[keep])
    return parts[keep], owner[keep]


def _box_cells(bounds: np.ndarray, half: float, resolution: float, n: int) -> tuple[np.ndarray, ...]:
    """The cells (one cell of margin included) whose centres may lie in each box ``[P, 4]``
    (xmin, ymin, xmax, ymax): the box's index, row and column of each, box after box."""
    lo = np.floor((bounds[:, :2] + half) / resolution - 0.5).astype(np.int64).clip(0, n - 1)  # [P, 2] (col, row)
    hi = np.ceil((bounds[:, 2:] + half) / resolution - 0.5).astype(np.int64).clip(0, n - 1)
    cols, rows = (hi - lo + 1).T
    count = rows * cols
    box = np.repeat(np.arange(len(bounds)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)  # the cell's place in its box
    return box, lo[box, 1] + k // cols[box], lo[box, 0] + k % cols[box]


def _within(blocked: np.ndarray, resolution: float, reach: float) -> np.ndarray:
    """``[B, n, n]``: True where a cell's centre lies within ``reach`` of a True cell's centre,
    measured as scipy's Euclidean distance transform measures it (``sqrt(di^2 + dj^2) *
    resolution``), for all grids at once: the disc of offsets, row by row, as a sliding window
    along the columns (from a running count) shifted along the rows."""
    B, n, _ = blocked.shape
    k = min(int(reach / resolution) + 1, n - 1)
    d = np.arange(-k, k + 1)
    disc = np.sqrt(d[:, None] ** 2 + d[None, :] ** 2) * resolution <= reach  # [2k+1, 2k+1]
    count = np.zeros((B, n, n + 1), np.int32)
    np.cumsum(blocked, axis=2, out=count[:, :, 1:])
    j = np.arange(n)
    out = np.zeros_like(blocked)
    windows: dict[int, np.ndarray] = {}  # half-width -> [B, n, n]: rows di and -di share one
    for di, row in zip(d, disc, strict=True):
        if not row.any():
            continue
        w = int(abs(d[row]).max())  # the disc's half-width on this row
        if w not in windows:
            windows[w] = count[:, :, np.minimum(j + w + 1, n)] > count[:, :, np.maximum(j - w, 0)]
        near = windows[w]
        if di >= 0:
            out[:, : n - di] |= near[:, di:]
        else:
            out[:, -di:] |= near[:, : n + di]
    return out


def blocked_grids(
    static_maps: Sequence[StaticMap], half: float, resolution: float, inflation: float, comfort: float = 0.0
) -> np.ndarray:
    """``[B, n, n]`` uint8, one grid per map, row i and column j the cell centred at ``(-half + (j
    + 1/2) res, -half + (i + 1/2) res)``: ``BLOCKED`` where the centre is within ``inflation`` of a
    wall (the borders included) or an obstacle (exact, from shapely), ``NEAR`` where it is within
    ``comfort`` of a BLOCKED cell's centre (on the grid: a cost band needs no more), else
    ``FREE``. All maps at once: every part grown in one call, and each tested only at the cell
    centres inside its bounding box, in one call (a centre is in the grown map exactly when it is
    in one grown part); about 3-5x faster than testing every centre against the merged map."""
    n = grid_size(2 * half, resolution)
    parts, owner = _grown_parts(static_maps, inflation)
    box, i, j = _box_cells(shapely.bounds(parts), half, resolution, n)
    c = -half + (np.arange(n) + 0.5) * resolution
    inside = shapely.intersects_xy(parts[box], c[j], c[i])
    blocked = np.zeros((len(static_maps), n, n), bool)
    blocked[owner[box[inside]], i[inside], j[inside]] = True
    grid = np.where(blocked, BLOCKED, FREE).astype(np.uint8)
    if comfort > 0:
        grid[~blocked & _within(blocked, resolution, comfort)] = NEAR
    return grid


def blocked_grid(
    static_map: StaticMap, half: float, resolution: float, inflation: float, comfort: float = 0.0
) -> np.ndarray:
    """``[n, n]``: :func:`blocked_grids` of one map."""
    return blocked_grids([static_map], half, resolution, inflation, comfort)[0]


def _cell(p: np.ndarray, half: float, resolution: float, n: int) -> tuple[int, int]:
    j = min(max(int((p[0] + half) / resolution), 0), n - 1)
    i = min(max(int((p[1] + half) / resolution), 0), n - 1)
    return i, j


def _nearest_free(grid: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    if grid[cell] != BLOCKED:
        return cell
    free = np.argwhere(grid != BLOCKED)
    if not len(free):
        return None
    k = int(np.argmin(((free - np.array(cell)) ** 2).sum(1)))
    return int(free[k, 0]), int(free[k, 1])


@njit(cache=True)
def _sees(grid, ax, ay, bx, by, half, res):
    """True when the segment a-b crosses no cell worse than its two ends' (FREE or NEAR; never
    a BLOCKED one), sampled every quarter cell: a shortcut between FREE cells keeps out of the
    comfort band, one inside a narrow passage may cross it."""
    n = grid.shape[0]
    limit = FREE
    for px, py in ((ax, ay), (bx, by)):
        j = int((px + half) / res)
        i = int((py + half) / res)
        if 0 <= i < n and 0 <= j < n:
            limit = max(limit, min(grid[i, j], NEAR))
    length = math.hypot(bx - ax, by - ay)
    steps = int(length / (0.25 * res)) + 1
    for s in range(steps + 1):
        f = s / steps
        j = int((ax + f * (bx - ax) + half) / res)
        i = int((ay + f * (by - ay) + half) / res)
        if 0 <= i < n and 0 <= j < n and grid[i, j] > limit:
            return False
    return True


@njit(cache=True)
def _pull_taut(grid, pts, half, res):
    """Indices of the corners kept: from each kept corner, the last point it sees (``_sees``)."""
    k = pts.shape[0]
    keep = np.empty(k, np.int64)
    keep[0] = 0
    m = 1
    i = 0
    while i < k - 1:
        j = i + 1
        while j + 1 < k and _sees(grid, pts[i, 0], pts[i, 1], pts[j + 1, 0], pts[j + 1, 1], half, res):
            j += 1
        keep[m] = j
        m += 1
        i = j
    return keep[:m]


def plan_path(grid: np.ndarray, start, goal, half: float, resolution: float) -> np.ndarray:
    """The path ``[k, 2]`` (k >= 2, m) from ``start`` to ``goal`` on ``blocked_grid``'s grid."""
    start = np.asarray(start, np.float64)
    goal = np.asarray(goal, np.float64)
    n = grid.shape[0]
    s = _nearest_free(grid, _cell(start, half, resolution, n))
    g = _nearest_free(grid, _cell(goal, half, resolution, n))
    cells = None
    if s is not None and g is not None:
        weights = np.array([1.0, NEAR_COST, np.inf], np.float32)[grid]
        cells = pyastar2d.astar_path(weights, s, g, allow_diagonal=True)
    if cells is None:
        return np.stack([start, goal])
    centres = -half + (np.asarray(cells, np.float64)[:, ::-1] + 0.5) * resolution  # (row, col) -> (x, y)
    pts = np.concatenate([start[None], centres, goal[None]])
    pts = pts[_pull_taut(grid, pts, half, resolution)]
    if len(pts) > MAX_PATH_POINTS:
        pts = pts[np.unique(np.linspace(0, len(pts) - 1, MAX_PATH_POINTS).round().astype(np.int64))]
    return pts


@njit(cache=True, inline="always")
def _clear_way(segments, a, b, radius):
    """True when a disc of ``radius`` moved from ``a`` to ``b`` touches none of ``segments``
    ``[W, 4]`` (zero-length rows are spare)."""
    for w in range(segments.shape[0]):
        cx, cy, dx, dy = segments[w, 0], segments[w, 1], segments[w, 2], segments[w, 3]
        if (cx != dx or cy != dy) and segment_segment_distance(a[0], a[1], b[0], b[1], cx, cy, dx, dy) < radius:
            return False
    return True


@njit(cache=True)
def goals_in_sight(segments, pos, goal, active, radius, waypoint):
    """Set the waypoint ``[E, R, 2]`` of every active robot whose goal is in sight to the goal:
    where its body (``radius`` [E, R]) driven straight at the goal touches none of its
    environment's ``segments`` ``[E, W, 4]`` (walls and polygon edges). Round obstacles, humans
    and robots do not count: the policy steers round those as it does without the planner, and
    the path leads only where a wall is in the way (``PlannerConfig.goal_in_sight``)."""
    es, rs = np.nonzero(active)
    for i in range(es.shape[0]):
        e, r = es[i], rs[i]
        if _clear_way(segments[e], pos[e, r], goal[e, r], radius[e, r]):
            waypoint[e, r, 0] = goal[e, r, 0]
            waypoint[e, r, 1] = goal[e, r, 1]


def path_length(pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum())


@njit(cache=True, inline="always")
def _leg(path, e, r, q):
    """Leg q of robot r's path in env e: its start, its direction vector and its length."""
    ax = path[e, r, q, 0]
    ay = path[e, r, q, 1]
    ux = path[e, r, q + 1, 0] - ax
    uy = path[e, r, q + 1, 1] - ay
    return ax, ay, ux, uy, math.sqrt(ux * ux + uy * uy)


@njit(cache=True)
def follow_paths(path, count, pos, active, lookahead, progress, remaining, waypoint, deviation):
    """Closest point, remaining length and waypoint of every active robot (module docstring).

    path [E, R, P, 2], count [E, R], pos [E, R, 2], active [E, R] in; progress [E, R] read and
    updated; remaining [E, R], waypoint [E, R, 2], deviation [E, R] (distance to the path)
    written where active.
    """
    E, R = count.shape
    for e in range(E):
        for r in range(R):
            if not active[e, r]:
                continue
            px = pos[e, r, 0]
            py = pos[e, r, 1]
            k = count[e, r]
            lo = progress[e, r] - _BACK
            hi = progress[e, r] + lookahead + 1.0
            best = math.inf
            best_s = 0.0
            s0 = 0.0
            total = 0.0
            for q in range(k - 1):
                ax, ay, ux, uy, seg = _leg(path, e, r, q)
                s1 = s0 + seg
                if s1 >= lo and s0 <= hi:
                    t = closest_param(px, py, ax, ay, ux, uy)
                    dx = px - (ax + t * ux)
                    dy = py - (ay + t * uy)
                    d2 = dx * dx + dy * dy
                    if d2 < best:
                        best = d2
                        best_s = s0 + t * seg
                s0 = s1
            total = s0
            if best == math.inf:  # the window missed the path (cannot happen for s in [0, total])
                best_s = progress[e, r]
                best = (px - path[e, r, k - 1, 0]) ** 2 + (py - path[e, r, k - 1, 1]) ** 2
            progress[e, r] = best_s
            d = math.sqrt(best)
            deviation[e, r] = d
            remaining[e, r] = total - best_s + d
            # the waypoint: lookahead further along the path, the goal beyond its end
            target = best_s + lookahead
            wx = path[e, r, k - 1, 0]
            wy = path[e, r, k - 1, 1]
            s0 = 0.0
            for q in range(k - 1):
                ax, ay, ux, uy, seg = _leg(path, e, r, q)
                if s0 + seg >= target and seg > 0.0:
                    f = (target - s0) / seg
                    wx = ax + f * ux
                    wy = ay + f * uy
                    break
                s0 += seg
            waypoint[e, r, 0] = wx
            waypoint[e, r, 1] = wy
