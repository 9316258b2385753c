"""Compiled rejection sampling of robot starts and goals (resets and respawns).

Respawns happen every few steps somewhere in a training batch, so drawing them must cost
microseconds: this kernel draws candidates one at a time from the caller's
``np.random.Generator`` (numba shares its bit generator, so results follow the seed) and checks
each against the world with plain loops. An impossible request raises
:class:`GenerationError` after a bounded number of tries instead of hanging.
"""

from __future__ import annotations

import math

import numba as nb

from hamron.sim.collision import norm as _norm
from hamron.sim.geometry import point_segment_distance

MARGIN = 0.05  # extra clearance between bodies at spawn (m)
CIRCLE_MARGIN = 1.0  # circle-crossing humans start this far inside the arena border (m)


class GenerationError(RuntimeError):
    """The scenario asks for a placement that could not be found (too crowded, blocked goals)."""


@nb.njit(cache=True)
def _clear_of_static(px, py, r, margin, obstacles, walls):
    for o in range(obstacles.shape[0]):
        if _norm(px - obstacles[o, 0], py - obstacles[o, 1]) < obstacles[o, 2] + r + margin:
            return False
    for w in range(walls.shape[0]):
        if point_segment_distance(px, py, walls[w, 0], walls[w, 1], walls[w, 2], walls[w, 3]) < r + margin:
            return False
    return True


@nb.njit(cache=True)
def spawn_robots(rng, envs, robots, pos, goal, radius, placed, human_pos, human_radius, obstacles,
                 walls, half, min_goal_distance, margin, human_margin, tries, found):
    """Draw start and goal for robot ``robots[m]`` of env ``envs[m]``, for each row m in order.

    pos, goal [E, R, 2] and placed [E, R] are updated in place (a placed robot blocks the later
    rows of its env). A start keeps clear of obstacles, walls, humans (with an extra
    ``human_margin``: they move) and placed robots; a goal of obstacles, walls and the goals of
    placed robots, at least ``min_goal_distance`` from the start. found [m] says which rows
    succeeded within ``tries`` candidates.
    """
    for m in range(envs.shape[0]):
        e, k = envs[m], robots[m]
        r = radius[e, k]
        lim = half - r
        found[m] = False
        placed[e, k] = False
        for _ in range(tries):
            sx, sy = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
            gx, gy = rng.uniform(-lim, lim), rng.uniform(-lim, lim)
            if _norm(gx - sx, gy - sy) < min_goal_distance:
                continue
            if not _clear_of_static(sx, sy, r, margin, obstacles[e], walls[e]):
                continue
            if not _clear_of_static(gx, gy, r, margin, obstacles[e], walls[e]):
                continue
            ok = True
            for h in range(human_pos.shape[1]):
                d = _norm(sx - human_pos[e, h, 0], sy - human_pos[e, h, 1])
                if d < human_radius[e, h] + r + margin + human_margin:
                    ok = False
                    break
            for j in range(pos.shape[1]):
                if not ok:
                    break
                if j == k or not placed[e, j]:
                    continue
                if _norm(sx - pos[e, j, 0], sy - pos[e, j, 1]) < radius[e, j] + r + margin:
                    ok = False
                if _norm(gx - goal[e, j, 0], gy - goal[e, j, 1]) < radius[e, j] + r + margin:
                    ok = False
            if ok:
                pos[e, k, 0], pos[e, k, 1] = sx, sy
                goal[e, k, 0], goal[e, k, 1] = gx, gy
                placed[e, k] = True
                found[m] = True
                break


CIRCLE_CROSSING, SQUARE_CROSSING, STATIC = 0, 1, 2
HUMAN_MODES = {"circle_crossing": CIRCLE_CROSSING, "square_crossing": SQUARE_CROSSING, "static": STATIC}


@nb.njit(cache=True)
def refresh_human_goals(rng, mode, n_fixed, pos, goal, start, speed, radius, obstacles, walls, half,
                        tolerance, inset, margin, tries):
    """Give every walking human that reached its goal a new one, in place.

    Fixed humans (index < n_fixed) walk back to where they came from. Random walkers get a goal
    on the far side: circle crossing, the opposite point of the circle of radius half - inset
    (jittered by up to 0.6 rad); square crossing, a random point on the opposite side. A goal is
    drawn until it is clear of obstacles and walls; after ``tries`` misses the human walks back
    to its start instead (known to be clear).
    """
    rc = half - inset
    for e in range(pos.shape[0]):
        for h in range(pos.shape[1]):
            if speed[e, h] <= 0.0:
                continue
            px, py = pos[e, h, 0], pos[e, h, 1]
            if _norm(px - goal[e, h, 0], py - goal[e, h, 1]) >= tolerance:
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
        if _norm(px - circles[c, 0], py - circles[c, 1]) < circles[c, 2] + r + margin:
            return False
    return True


@nb.njit(cache=True)
def spawn_obstacles(rng, envs, obstacles, n_fixed, radius_min, radius_max, keep_clear, walls, half, margin,
                    tries, found):
    """Draw the random obstacles ``n_fixed..O-1`` of each env in ``envs``, in place.

    Each is clear of the walls, of the obstacles before it and of ``keep_clear [F, 3]`` (fixed
    agents' starts and goals). found [len(envs)] is False where some obstacle found no place.
    """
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


@nb.njit(cache=True)
def spawn_humans(rng, envs, mode, n_fixed, pos, goal, start, radius, obstacles, keep_clear, walls, half, inset,
                 margin, tries, found):
    """Draw start and goal of the random humans ``n_fixed..H-1`` of each env in ``envs``.

    Circle crossing: start on the circle of radius half - inset (jittered by up to 0.3 m), goal
    at the opposite point; square crossing: start on one side, goal on the opposite one; static:
    goal = start anywhere. Starts keep clear of obstacles, walls, earlier humans and
    ``keep_clear [F, 3]`` (fixed robots' starts); goals of obstacles and walls.
    """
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
                    if _norm(sx - pos[e, j, 0], sy - pos[e, j, 1]) < radius[e, j] + r + margin:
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
