"""Random placement of obstacles, humans, robots and goals, vectorised over environments.

Placement is rejection sampling done in batches: for every environment still waiting, K
candidates are drawn at once and the first clear one is taken. Entities of one kind are placed
one index at a time (so that the i-th entity avoids the ones before it). An impossible request
raises :class:`GenerationError` after a bounded number of rounds instead of hanging.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

CANDIDATES = 32  # candidates drawn per environment and round
ROUNDS = 60  # rounds before giving up
MARGIN = 0.05  # extra clearance between bodies at spawn (m)
CIRCLE_MARGIN = 1.0  # circle-crossing humans start this far inside the arena border (m)


class GenerationError(RuntimeError):
    """The scenario asks for a placement that could not be found (too crowded, blocked goals)."""


def segment_distance(p: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance from points ``p [..., 2]`` to segments ``seg [..., 4]`` (broadcast)."""
    a, b = seg[..., 0:2], seg[..., 2:4]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def clear_of(points: np.ndarray, radius: np.ndarray, circles: np.ndarray, segments: np.ndarray, margin: float) -> np.ndarray:
    """Which candidate points are clear of circles and segments.

    points [m, K, 2]; radius [m]; circles [m, C, 3] (a circle with r < 0 is ignored);
    segments [m, W, 4]. Returns ok [m, K].
    """
    ok = np.ones(points.shape[:2], dtype=bool)
    if circles.shape[1]:
        d = np.linalg.norm(points[:, :, None, :] - circles[:, None, :, :2], axis=-1)  # [m, K, C]
        need = circles[:, None, :, 2] + radius[:, None, None] + margin
        ok &= ((d >= need) | (circles[:, None, :, 2] < 0)).all(-1)
    if segments.shape[1]:
        d = segment_distance(points[:, :, None, :], segments[:, None, :, :])  # [m, K, W]
        ok &= (d >= radius[:, None, None] + margin).all(-1)
    return ok


Proposal = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]
Check = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def place(propose: Proposal, check: Check, m: int, what: str, strict: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw one (start, goal) pair for each of ``m`` rows.

    ``propose(rows, K) -> (start [len(rows), K, 2], goal [len(rows), K, 2])`` draws candidates;
    ``check(rows, start, goal) -> ok [len(rows), K]`` accepts them. Returns start [m, 2],
    goal [m, 2] and found [m]; raises GenerationError when ``strict`` and a row found none.
    """
    start = np.zeros((m, 2))
    goal = np.zeros((m, 2))
    found = np.zeros(m, dtype=bool)
    todo = np.arange(m)
    for _ in range(ROUNDS):
        if todo.size == 0:
            break
        s, g = propose(todo, CANDIDATES)
        ok = check(todo, s, g)
        has = ok.any(axis=1)
        first = ok.argmax(axis=1)
        rows = todo[has]
        start[rows] = s[has, first[has]]
        goal[rows] = g[has, first[has]]
        found[rows] = True
        todo = todo[~has]
    if strict and todo.size:
        raise GenerationError(
            f"could not place {what} after {ROUNDS * CANDIDATES} tries: the scenario is too crowded"
            " or its free space is blocked"
        )
    return start, goal, found


def uniform_points(rng: np.random.Generator, shape: tuple[int, ...], half: float, margin: np.ndarray | float) -> np.ndarray:
    """Uniform points in the square [-half + margin, half - margin]^2; margin broadcasts to shape."""
    lim = half - np.asarray(margin)
    return rng.uniform(-1.0, 1.0, size=(*shape, 2)) * np.asarray(lim)[..., None]


def crossing_points(rng: np.random.Generator, mode: str, shape: tuple[int, ...], half: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal of a walking human: 'circle_crossing' or 'square_crossing'."""
    if mode == "circle_crossing":
        rc = half - CIRCLE_MARGIN
        theta = rng.uniform(-np.pi, np.pi, size=shape)
        unit = np.stack([np.cos(theta), np.sin(theta)], -1)
        start = rc * unit + rng.uniform(-0.3, 0.3, size=(*shape, 2))
        goal = -rc * unit + rng.uniform(-0.3, 0.3, size=(*shape, 2))
        return start, goal
    if mode == "square_crossing":
        side = half - CIRCLE_MARGIN
        sign = rng.choice([-1.0, 1.0], size=shape)
        along = rng.uniform(-side, side, size=(*shape, 2))
        start = np.stack([sign * side, along[..., 0]], -1)
        goal = np.stack([-sign * side, along[..., 1]], -1)
        swap = rng.random(shape) < 0.5  # cross left-right or bottom-top
        start[swap] = start[swap][:, ::-1]
        goal[swap] = goal[swap][:, ::-1]
        return start, goal
    raise ValueError(f"unknown human mode {mode!r}")
