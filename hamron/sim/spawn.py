"""Compiled rejection sampling of robot starts and goals (resets and respawns).

Respawns happen every few steps somewhere in a training batch, so drawing them must cost
microseconds: this kernel draws candidates one at a time from the caller's
``np.random.Generator`` (numba shares its bit generator, so results follow the seed) and checks
each against the world with plain loops. An impossible request raises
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
from hamron.sim.geometry import norm, point_segment_distance

MARGIN = 0.05  # extra clearance between bodies at spawn (m)
CIRCLE_MARGIN = 1.0  # circle-crossing humans start this far inside the arena border (m)


class GenerationError(RuntimeError):
    """The scenario asks for a placement that could not be found (too crowded, blocked goals)."""


@bundle
class Layout(NamedTuple):
    """The static world of every environment (float64, C-contiguous)."""

    obstacles: np.ndarray  # [E, O, 3] circles (x, y, r) (m); spawn_obstacles writes them
    walls: np.ndarray  # [E, W, 4] segments (x1, y1, x2, y2) (m)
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


@nb.njit(cache=True)
def _clear_of_static(px, py, r, margin, obstacles, walls):
    for o in range(obstacles.shape[0]):
        if norm(px - obstacles[o, 0], py - obstacles[o, 1]) < obstacles[o, 2] + r + margin:
            return False
    for w in range(walls.shape[0]):
        if point_segment_distance(px, py, walls[w, 0], walls[w, 1], walls[w, 2], walls[w, 3]) < r + margin:
            return False
    return True


def spawn_robots(rng, rows: RobotRows, robots: Robots, humans: Humans, layout: Layout, clearance: RobotClearance,
                 rules: SpawnRules, found: np.ndarray) -> None:
    """Draw start and goal for each of ``rows`` (``RobotRows``), in order.

    ``robots`` pos, goal and placed are updated in place (a placed robot blocks the later rows
    of its env). A start keeps clear of obstacles, walls, humans (with an extra
    ``clearance.human_margin``: they move) and placed robots; a goal of obstacles, walls and the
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
    obstacles, walls, half = layout.obstacles, layout.walls, layout.half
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
            if not _clear_of_static(sx, sy, r, margin, obstacles[e], walls[e]):
                continue
            if not _clear_of_static(gx, gy, r, margin, obstacles[e], walls[e]):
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
    drawn until it is clear of obstacles and walls; after ``rules.tries`` misses the human walks
    back to its start instead (known to be clear).
    """
    _refresh_human_goals(rng, tuple(humans), tuple(layout), tuple(motion), tuple(rules))


@nb.njit(cache=True)
def _refresh_human_goals(rng, humans, layout, motion, rules):
    humans, layout, motion, rules = Humans(*humans), Layout(*layout), HumanMotion(*motion), SpawnRules(*rules)
    pos, goal, start, speed, radius = humans.pos, humans.goal, humans.start, humans.speed, humans.radius
    obstacles, walls, half = layout.obstacles, layout.walls, layout.half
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
                    if _clear_of_static(gx, gy, radius[e, h], margin, obstacles[e], walls[e]):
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

    Each is clear of the walls, of the obstacles before it and of ``keep_clear [F, 3]`` (fixed
    agents' starts and goals). found [len(envs)] is False where some obstacle found no place.
    """
    _spawn_obstacles(rng, envs, tuple(layout), tuple(draw), keep_clear, tuple(rules), found)


@nb.njit(cache=True)
def _spawn_obstacles(rng, envs, layout, draw, keep_clear, rules, found):
    layout, draw, rules = Layout(*layout), ObstacleDraw(*draw), SpawnRules(*rules)
    obstacles, walls, half = layout.obstacles, layout.walls, layout.half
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
                if (_clear_of_static(x, y, r, margin, obstacles[e, :k], walls[e])
                        and _clear_of_circles(x, y, r, margin, keep_clear, keep_clear.shape[0])):
                    ok = True
                    break
            if not ok:
                found[m] = False
                break
            obstacles[e, k, 0], obstacles[e, k, 1], obstacles[e, k, 2] = x, y, r


def spawn_humans(rng, envs: np.ndarray, humans: Humans, layout: Layout, motion: HumanMotion, keep_clear: np.ndarray,
                 rules: SpawnRules, found: np.ndarray) -> None:
    """Draw start and goal of the random humans ``motion.n_fixed..H-1`` of each env in ``envs``.

    Circle crossing: start on the circle of radius half - inset (jittered by up to 0.3 m), goal
    at the opposite point; square crossing: start on one side, goal on the opposite one; static:
    goal = start anywhere. Starts keep clear of obstacles, walls, earlier humans and
    ``keep_clear [F, 3]`` (fixed robots' starts); goals of obstacles and walls.
    """
    _spawn_humans(rng, envs, tuple(humans), tuple(layout), tuple(motion), keep_clear, tuple(rules), found)


@nb.njit(cache=True)
def _spawn_humans(rng, envs, humans, layout, motion, keep_clear, rules, found):
    humans, layout, motion, rules = Humans(*humans), Layout(*layout), HumanMotion(*motion), SpawnRules(*rules)
    pos, goal, start, radius = humans.pos, humans.goal, humans.start, humans.radius
    obstacles, walls, half = layout.obstacles, layout.walls, layout.half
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
                if not _clear_of_static(sx, sy, r, margin, obstacles[e], walls[e]):
                    continue
                if not _clear_of_static(gx, gy, r, margin, obstacles[e], walls[e]):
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
