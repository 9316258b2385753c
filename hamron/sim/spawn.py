"""Compiled rejection sampling of robot starts and goals (resets and respawns).

Respawns happen every few steps somewhere in a training batch, so drawing them must cost
microseconds: this kernel draws candidates one at a time from the caller's
``np.random.Generator`` (numba shares its bit generator, so results follow the seed) and checks
each against the world with plain loops (circles, segments, and a crossing-number test for
being inside a polygon obstacle). An impossible request raises
:class:`GenerationError` after a bounded number of tries instead of hanging. The kernels take
the world and the rules as named bundles (``Layout``, ``Humans``, ``Robots``, ...; plain tuples
inside numba, see ``hamron.sim.parallel``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from hamron.sim.bundle import bundle
from hamron.sim.geometry import norm, point_in_polygon, point_segment_distance, segment_segment_distance

MARGIN = 0.05  # extra clearance between bodies at spawn (m)
CIRCLE_MARGIN = 1.0  # circle-crossing humans start this far inside the arena border (m)


class GenerationError(RuntimeError):
    """The scenario asks for a placement that could not be found (too crowded, blocked goals)."""


@bundle
class Layout(NamedTuple):
    """The static world of every environment (float64, C-contiguous)."""

    obstacles: np.ndarray  # [E, O, 3] circles (x, y, r) (m); spawn_obstacles writes them
    walls: np.ndarray  # [E, S, 4] segments (x1, y1, x2, y2) (m): walls, then polygon edges (spawn_boxes writes the random boxes')
    polygons: np.ndarray  # [G + 1] int64: walls[:, :polygons[0]] are walls; polygon g's edges are walls[:, polygons[g]:polygons[g + 1]]
    half: float  # arena half-width (m)


@bundle
class SpawnRules(NamedTuple):
    margin: float  # extra clearance between bodies (m)
    tries: int  # candidates per entity before giving up


@bundle
class Humans(NamedTuple):
    """The humans' arrays (float64), updated in place by the kernels that place them."""

    pos: np.ndarray  # [E, H, 2] (m)
    goal: np.ndarray  # [E, H, 2] (m)
    start: np.ndarray  # [E, H, 2] (m) where a human walks back to
    radius: np.ndarray  # [E, H] (m)
    speed: np.ndarray  # [E, H] preferred speed (m/s); 0: standing


@bundle
class HumanMotion(NamedTuple):
    """How the humans walk."""

    mode: int  # CIRCLE_CROSSING, SQUARE_CROSSING or STATIC
    n_fixed: int  # humans [0, n_fixed) are the scenario's fixed ones: placed by the caller
    inset: float  # crossing humans start this far inside the arena border (m)
    goal_tolerance: float  # a human this close to its goal gets a new one (m)


@bundle
class Robots(NamedTuple):
    """The robots' arrays, updated in place by ``spawn_robots``."""

    pos: np.ndarray  # [E, R, 2] starts (m)
    goal: np.ndarray  # [E, R, 2] (m)
    radius: np.ndarray  # [E, R] (m)
    placed: np.ndarray  # [E, R] bool: placed robots block the later ones


@bundle
class RobotRows(NamedTuple):
    """Which robots to place: robot ``robot[m]`` of environment ``env[m]``, m in order."""

    env: np.ndarray  # [M] int64
    robot: np.ndarray  # [M] int64


@bundle
class RobotClearance(NamedTuple):
    min_goal_distance: float  # start to goal, at least (m)
    human_margin: float  # extra berth around humans: they move (m)


@bundle
class ObstacleDraw(NamedTuple):
    n_fixed: int  # obstacles [0, n_fixed) are the scenario's fixed ones: placed by the caller
    radius_min: float  # (m)
    radius_max: float  # (m)


@bundle
class BoxDraw(NamedTuple):
    first: int  # polygons [first, G) of the Layout are the random boxes (4 edges each); those before are fixed
    n_fixed_circles: int  # obstacles [0, n_fixed_circles) are fixed; the random circles are drawn after the boxes
    width_min: float  # (m)
    width_max: float  # (m)
    height_min: float  # (m)
    height_max: float  # (m)


@nb.njit(cache=True)
def _clear_of_static(px, py, r, margin, obstacles, walls, polygons):
    """A disc of radius r + margin at (px, py) is clear of the circles, of every segment (walls
    and polygon edges) and not inside a polygon (``Layout.polygons`` offsets)."""
    for o in range(obstacles.shape[0]):
        if norm(px - obstacles[o, 0], py - obstacles[o, 1]) < obstacles[o, 2] + r + margin:
            return False
    for w in range(walls.shape[0]):
        if point_segment_distance(px, py, walls[w, 0], walls[w, 1], walls[w, 2], walls[w, 3]) < r + margin:
            return False
    for g in range(polygons.shape[0] - 1):
        if point_in_polygon(px, py, walls, polygons[g], polygons[g + 1]):
            return False
    return True


def spawn_robots(rng, rows: RobotRows, robots: Robots, humans: Humans, layout: Layout, clearance: RobotClearance,
                 rules: SpawnRules, found: np.ndarray) -> None:
    """Draw start and goal for each of ``rows`` (``RobotRows``), in order.

    ``robots`` pos, goal and placed are updated in place (a placed robot blocks the later rows
    of its env). A start keeps clear of obstacles, walls, polygons, humans (with an extra
    ``clearance.human_margin``: they move) and placed robots; a goal of obstacles, walls, polygons and the
    goals of placed robots, at least ``clearance.min_goal_distance`` from the start. found [M]
    says which rows succeeded within ``rules.tries`` candidates.
    """
    _spawn_robots(rng, tuple(rows), tuple(robots), tuple(humans), tuple(layout), tuple(clearance), tuple(rules), found)


@nb.njit(cache=True)
def _spawn_robots(rng, rows, robots, humans, layout, clearance, rules, found):
    rows, robots, humans, layout = RobotRows(*rows), Robots(*robots), Humans(*humans), Layout(*layout)
    clearance, rules = RobotClearance(*clearance), SpawnRules(*rules)
    pos, goal, radius, placed = robots.pos, robots.goal, robots.radius, robots.placed
    human_pos, human_radius = humans.pos, humans.radius
    obstacles, walls, polygons, half = layout.obstacles, layout.walls, layout.polygons, layout.half
    min_goal_distance, human_margin = clearance.min_goal_distance, clearance.human_margin
    margin, tries = rules.margin, rules.tries
    for m in range(rows.env.shape[0]):
        e, k = rows.env[m], rows.robot[m]
        r = radius[e, k]
        lim = half - r
        found[m] = False
        placed[e, k] = False
        for _ in range(tries):
            sx, sy = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
            gx, gy = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
            if norm(gx - sx, gy - sy) < min_goal_distance:
                continue
            if not _clear_of_static(sx, sy, r, margin, obstacles[e], walls[e], polygons):
                continue
            if not _clear_of_static(gx, gy, r, margin, obstacles[e], walls[e], polygons):
                continue
            ok = True
            for h in range(human_pos.shape[1]):
                d = norm(sx - human_pos[e, h, 0], sy - human_pos[e, h, 1])
                if d < human_radius[e, h] + r + margin + human_margin:
                    ok = False
                    break
            for j in range(pos.shape[1]):
                if not ok:
                    break
                if j == k or not placed[e, j]:
                    continue
                if norm(sx - pos[e, j, 0], sy - pos[e, j, 1]) < radius[e, j] + r + margin:
                    ok = False
                if norm(gx - goal[e, j, 0], gy - goal[e, j, 1]) < radius[e, j] + r + margin:
                    ok = False
            if ok:
                pos[e, k, 0], pos[e, k, 1] = sx, sy
                goal[e, k, 0], goal[e, k, 1] = gx, gy
                placed[e, k] = True
                found[m] = True
                break


CIRCLE_CROSSING, SQUARE_CROSSING, STATIC = 0, 1, 2
HUMAN_MODES = {"circle_crossing": CIRCLE_CROSSING, "square_crossing": SQUARE_CROSSING, "static": STATIC}


def refresh_human_goals(rng, humans: Humans, layout: Layout, motion: HumanMotion, rules: SpawnRules) -> None:
    """Give every walking human that reached its goal a new one, in place.

    Fixed humans (index < n_fixed) walk back to where they came from. Random walkers get a goal
    on the far side: circle crossing, the opposite point of the circle of radius half - inset
    (jittered by up to 0.6 rad); square crossing, a random point on the opposite side. A goal is
    drawn until it is clear of obstacles, walls and polygons; after ``rules.tries`` misses the human walks
    back to its start instead (known to be clear).
    """
    _refresh_human_goals(rng, tuple(humans), tuple(layout), tuple(motion), tuple(rules))


@nb.njit(cache=True)
def _refresh_human_goals(rng, humans, layout, motion, rules):
    humans, layout, motion, rules = Humans(*humans), Layout(*layout), HumanMotion(*motion), SpawnRules(*rules)
    pos, goal, start, speed, radius = humans.pos, humans.goal, humans.start, humans.speed, humans.radius
    obstacles, walls, polygons, half = layout.obstacles, layout.walls, layout.polygons, layout.half
    mode, n_fixed, inset, tolerance = motion.mode, motion.n_fixed, motion.inset, motion.goal_tolerance
    margin, tries = rules.margin, rules.tries
    rc = half - inset
    for e in range(pos.shape[0]):
        for h in range(pos.shape[1]):
            if speed[e, h] <= 0.0:
                continue
            px, py = pos[e, h, 0], pos[e, h, 1]
            if norm(px - goal[e, h, 0], py - goal[e, h, 1]) >= tolerance:
                continue
            old_x, old_y = goal[e, h, 0], goal[e, h, 1]
            nx, ny = start[e, h, 0], start[e, h, 1]
            if h >= n_fixed and mode != STATIC:
                for _ in range(tries):
                    if mode == CIRCLE_CROSSING:
                        theta = math.atan2(-py, -px) + rng.uniform(-0.6, 0.6)
                        gx, gy = rc * math.cos(theta), rc * math.sin(theta)
                    elif abs(px) >= abs(py):  # square crossing, left <-> right
                        gx, gy = -math.copysign(rc, px), rng.uniform(-rc, rc)
                    else:  # square crossing, bottom <-> top
                        gx, gy = rng.uniform(-rc, rc), -math.copysign(rc, py)
                    if _clear_of_static(gx, gy, radius[e, h], margin, obstacles[e], walls[e], polygons):
                        nx, ny = gx, gy
                        break
            goal[e, h, 0], goal[e, h, 1] = nx, ny
            start[e, h, 0], start[e, h, 1] = old_x, old_y


@nb.njit(cache=True)
def _clear_of_circles(px, py, r, margin, circles, count):
    """Clear of the first ``count`` circles (x, y, radius) of ``circles``."""
    for c in range(count):
        if norm(px - circles[c, 0], py - circles[c, 1]) < circles[c, 2] + r + margin:
            return False
    return True


def spawn_obstacles(rng, envs: np.ndarray, layout: Layout, draw: ObstacleDraw, keep_clear: np.ndarray,
                    rules: SpawnRules, found: np.ndarray) -> None:
    """Draw the random obstacles ``draw.n_fixed..O-1`` of each env in ``envs`` into
    ``layout.obstacles``, in place.

    Each is clear of the walls, of the polygons (fixed and random boxes), of the obstacles before
    it and of ``keep_clear [F, 3]`` (fixed agents' starts and goals). found [len(envs)] is False where some obstacle found no place.
    """
    _spawn_obstacles(rng, envs, tuple(layout), tuple(draw), keep_clear, tuple(rules), found)


@nb.njit(cache=True)
def _spawn_obstacles(rng, envs, layout, draw, keep_clear, rules, found):
    layout, draw, rules = Layout(*layout), ObstacleDraw(*draw), SpawnRules(*rules)
    obstacles, walls, polygons, half = layout.obstacles, layout.walls, layout.polygons, layout.half
    n_fixed, radius_min, radius_max = draw.n_fixed, draw.radius_min, draw.radius_max
    margin, tries = rules.margin, rules.tries
    for m in range(envs.shape[0]):
        e = envs[m]
        found[m] = True
        for k in range(n_fixed, obstacles.shape[1]):
            r = rng.uniform(radius_min, radius_max)
            lim = half - r
            ok = False
            for _ in range(tries):
                x, y = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
                if (_clear_of_static(x, y, r, margin, obstacles[e, :k], walls[e], polygons)
                        and _clear_of_circles(x, y, r, margin, keep_clear, keep_clear.shape[0])):
                    ok = True
                    break
            if not ok:
                found[m] = False
                break
            obstacles[e, k, 0], obstacles[e, k, 1], obstacles[e, k, 2] = x, y, r


def spawn_boxes(rng, envs: np.ndarray, layout: Layout, draw: BoxDraw, keep_clear: np.ndarray, rules: SpawnRules,
                found: np.ndarray) -> None:
    """Draw the random boxes (polygons ``draw.first..G-1``) of each env in ``envs`` into
    ``layout.walls``, in place: 4 edges each, counter-clockwise.

    Each box's width, height and yaw (in [0, pi)) are drawn first, then its centre until the box
    keeps ``rules.margin`` from the walls, the fixed polygons, the boxes before it, the fixed
    circles (``draw.n_fixed_circles``) and ``keep_clear [F, 3]`` (fixed agents' starts and goals);
    the random circles are drawn after the boxes and keep clear of them. found [len(envs)] is
    False where some box found no place.
    """
    _spawn_boxes(rng, envs, tuple(layout), tuple(draw), keep_clear, tuple(rules), found)


@nb.njit(cache=True)
def box_edges(x, y, w, h, yaw, out):
    """The 4 edges [4, 4] (x1, y1, x2, y2) of the w x h box centred at (x, y) and turned by yaw,
    counter-clockwise from the corner (-w/2, -h/2) of its own frame, into ``out``."""
    c, s = math.cos(yaw), math.sin(yaw)
    for i in range(4):
        u = 0.5 * w if i == 1 or i == 2 else -0.5 * w
        v = 0.5 * h if i >= 2 else -0.5 * h
        out[i, 0] = x + c * u - s * v
        out[i, 1] = y + s * u + c * v
    for i in range(4):
        out[(i + 3) % 4, 2] = out[i, 0]
        out[(i + 3) % 4, 3] = out[i, 1]


@nb.njit(cache=True)
def _disc_clear_of_polygon(px, py, reach, edges, lo, hi):
    """The disc of radius ``reach`` at (px, py) keeps clear of the polygon edges[lo:hi]."""
    for i in range(lo, hi):
        if point_segment_distance(px, py, edges[i, 0], edges[i, 1], edges[i, 2], edges[i, 3]) < reach:
            return False
    return not point_in_polygon(px, py, edges, lo, hi)


@nb.njit(cache=True)
def _box_clear(box, margin, circles, n_circles, keep_clear, walls, n_walls, polygons, n_polygons):
    """The box (its edges [4, 4]) keeps ``margin`` from the first ``n_circles`` circles, the
    ``keep_clear`` circles, the walls [0, n_walls) and the first ``n_polygons`` polygons."""
    for c in range(n_circles):
        if not _disc_clear_of_polygon(circles[c, 0], circles[c, 1], circles[c, 2] + margin, box, 0, 4):
            return False
    for c in range(keep_clear.shape[0]):
        if not _disc_clear_of_polygon(keep_clear[c, 0], keep_clear[c, 1], keep_clear[c, 2] + margin, box, 0, 4):
            return False
    for k in range(n_walls):
        for i in range(4):
            if segment_segment_distance(box[i, 0], box[i, 1], box[i, 2], box[i, 3],
                                        walls[k, 0], walls[k, 1], walls[k, 2], walls[k, 3]) < margin:
                return False
        if point_in_polygon(walls[k, 0], walls[k, 1], box, 0, 4):  # a wall wholly inside the box
            return False
    for g in range(n_polygons):
        lo, hi = polygons[g], polygons[g + 1]
        for k in range(lo, hi):
            for i in range(4):
                if segment_segment_distance(box[i, 0], box[i, 1], box[i, 2], box[i, 3],
                                            walls[k, 0], walls[k, 1], walls[k, 2], walls[k, 3]) < margin:
                    return False
        # no edges near each other: overlapping only if one holds the other
        if point_in_polygon(box[0, 0], box[0, 1], walls, lo, hi) or point_in_polygon(walls[lo, 0], walls[lo, 1], box, 0, 4):
            return False
    return True


@nb.njit(cache=True)
def _spawn_boxes(rng, envs, layout, draw, keep_clear, rules, found):
    layout, draw, rules = Layout(*layout), BoxDraw(*draw), SpawnRules(*rules)
    obstacles, walls, polygons, half = layout.obstacles, layout.walls, layout.polygons, layout.half
    margin, tries = rules.margin, rules.tries
    box = np.empty((4, 4))
    for m in range(envs.shape[0]):
        e = envs[m]
        found[m] = True
        for g in range(draw.first, polygons.shape[0] - 1):
            w = rng.uniform(draw.width_min, draw.width_max)
            h = rng.uniform(draw.height_min, draw.height_max)
            yaw = rng.uniform(0.0, math.pi)
            lim = half - 0.5 * math.sqrt(w * w + h * h)
            ok = False
            for _ in range(tries):
                box_edges(rng.uniform(-lim, lim), rng.uniform(-lim, lim), w, h, yaw, box)
                if _box_clear(box, margin, obstacles[e], draw.n_fixed_circles, keep_clear, walls[e], polygons[0],
                              polygons, g):
                    ok = True
                    break
            if not ok:
                found[m] = False
                break
            walls[e, polygons[g] : polygons[g] + 4] = box


def spawn_humans(rng, envs: np.ndarray, humans: Humans, layout: Layout, motion: HumanMotion, keep_clear: np.ndarray,
                 rules: SpawnRules, found: np.ndarray) -> None:
    """Draw start and goal of the random humans ``motion.n_fixed..H-1`` of each env in ``envs``.

    Circle crossing: start on the circle of radius half - inset (jittered by up to 0.3 m), goal
    at the opposite point; square crossing: start on one side, goal on the opposite one; static:
    goal = start anywhere. Starts keep clear of obstacles, walls, polygons, earlier humans and
    ``keep_clear [F, 3]`` (fixed robots' starts); goals of obstacles, walls and polygons.
    """
    _spawn_humans(rng, envs, tuple(humans), tuple(layout), tuple(motion), keep_clear, tuple(rules), found)


@nb.njit(cache=True)
def _spawn_humans(rng, envs, humans, layout, motion, keep_clear, rules, found):
    humans, layout, motion, rules = Humans(*humans), Layout(*layout), HumanMotion(*motion), SpawnRules(*rules)
    pos, goal, start, radius = humans.pos, humans.goal, humans.start, humans.radius
    obstacles, walls, polygons, half = layout.obstacles, layout.walls, layout.polygons, layout.half
    mode, n_fixed, inset = motion.mode, motion.n_fixed, motion.inset
    margin, tries = rules.margin, rules.tries
    rc = half - inset
    for m in range(envs.shape[0]):
        e = envs[m]
        found[m] = True
        for k in range(n_fixed, pos.shape[1]):
            r = radius[e, k]
            ok = False
            for _ in range(tries):
                if mode == CIRCLE_CROSSING:
                    th = rng.uniform(-math.pi, math.pi)
                    c, s = math.cos(th), math.sin(th)
                    sx, sy = rc * c + rng.uniform(-0.3, 0.3), rc * s + rng.uniform(-0.3, 0.3)
                    gx, gy = -rc * c + rng.uniform(-0.3, 0.3), -rc * s + rng.uniform(-0.3, 0.3)
                elif mode == SQUARE_CROSSING:
                    side = 1.0 if rng.random() < 0.5 else -1.0
                    a, b = rng.uniform(-rc, rc), rng.uniform(-rc, rc)
                    if rng.random() < 0.5:  # left <-> right
                        sx, sy, gx, gy = side * rc, a, -side * rc, b
                    else:  # bottom <-> top
                        sx, sy, gx, gy = a, side * rc, b, -side * rc
                else:  # standing
                    lim = half - r
                    sx, sy = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
                    gx, gy = sx, sy
                if not _clear_of_static(sx, sy, r, margin, obstacles[e], walls[e], polygons):
                    continue
                if not _clear_of_static(gx, gy, r, margin, obstacles[e], walls[e], polygons):
                    continue
                if not _clear_of_circles(sx, sy, r, margin, keep_clear, keep_clear.shape[0]):
                    continue
                clear = True
                for j in range(k):
                    if norm(sx - pos[e, j, 0], sy - pos[e, j, 1]) < radius[e, j] + r + margin:
                        clear = False
                        break
                if clear:
                    ok = True
                    break
            if not ok:
                found[m] = False
                break
            pos[e, k, 0], pos[e, k, 1] = sx, sy
            goal[e, k, 0], goal[e, k, 1] = gx, gy
            start[e, k, 0], start[e, k, 1] = sx, sy
