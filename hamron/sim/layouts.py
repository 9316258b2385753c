"""Procedural wall layouts, drawn fresh at every reset (``Scenario.layout``).

The scenes users build are corridors, doorways and rooms; a policy trained on one open arena
meets them unprepared. A layout is drawn per environment and reset from the scenario's
weighted kinds (all walls axis-aligned except the random segments; ``a`` = arena half size):

- ``corridor``: two parallel walls ``corridor_width`` apart, 0.5-0.75 of the arena long, along
  x or y, shifted up to 1.5 m off the centre across and 1 m along.
- ``doorway``: one wall across the whole arena at up to 2.5 m off the centre, cut by 1 or 2
  doors of ``door_width`` (3 pieces at most).
- ``rooms``: two crossing walls from border to border, meeting within 1.5 m of the centre,
  each of the four arms cut by one door: four rooms, each with two doors (8 pieces).
- ``segments``: ``segment_count`` walls of ``segment_length`` anywhere at any angle, inside
  the arena (they may cross, and may now and then close off a pocket).

Every door keeps 0.5 m of wall from the arm's ends. The rows a layout does not use are
zero-length segments far outside the arena (``UNUSED``), which every kernel skips: the LiDAR
and social force ignore zero-length segments, and the swept test and spawning never reach them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["KINDS", "UNUSED", "draw_layout", "in_use", "rows_needed"]

KINDS = ("corridor", "doorway", "rooms", "segments")
UNUSED = 1.0e6  # coordinate of the rows a layout leaves unused (m)
_DOOR_END = 0.5  # wall kept at each end of an arm with a door (m)


def in_use(walls: np.ndarray) -> np.ndarray:
    """``[...]`` bool of wall rows ``[..., 4]``: False for a layout's spare (zero-length) rows."""
    walls = np.asarray(walls)
    return (walls[..., :2] != walls[..., 2:]).any(-1)


def rows_needed(kind: str, segment_count_max: int) -> int:
    """Wall rows the kind can fill at most."""
    return {"corridor": 2, "doorway": 3, "rooms": 8, "segments": segment_count_max}[kind]


def _cut(lo: float, hi: float, doors: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The pieces of [lo, hi] outside the (sorted, disjoint) door intervals."""
    pieces, at = [], lo
    for a, b in doors:
        if a > at:
            pieces.append((at, a))
        at = b
    if hi > at:
        pieces.append((at, hi))
    return pieces


def _doors(rng: np.random.Generator, lo: float, hi: float, n: int, width: tuple[float, float]) -> list[tuple[float, float]]:
    """``n`` disjoint doors on [lo, hi], each 0.5 m clear of the ends (fewer if they do not fit)."""
    doors: list[tuple[float, float]] = []
    for _ in range(n * 20):
        if len(doors) == n:
            break
        w = rng.uniform(*width)
        if hi - lo - 2 * _DOOR_END < w:
            break
        c = rng.uniform(lo + _DOOR_END + w / 2, hi - _DOOR_END - w / 2)
        if all(c + w / 2 + _DOOR_END <= a or c - w / 2 - _DOOR_END >= b for a, b in doors):
            doors.append((c - w / 2, c + w / 2))
    return sorted(doors)


def _line(axis: int, at: float, a: float, b: float) -> tuple[float, float, float, float]:
    """The segment from a to b along ``axis`` (0: x) at ``at`` across it."""
    return (a, at, b, at) if axis == 0 else (at, a, at, b)


def draw_layout(
    rng: np.random.Generator,
    kind: str,
    half: float,
    door_width: tuple[float, float],
    corridor_width: tuple[float, float],
    segment_count: tuple[int, int],
    segment_length: tuple[float, float],
) -> np.ndarray:
    """One layout of ``kind`` in an arena of half size ``half``: walls ``[k, 4]`` (m)."""
    walls: list[tuple[float, float, float, float]] = []
    if kind == "corridor":
        axis = int(rng.integers(2))
        width = rng.uniform(*corridor_width)
        length = rng.uniform(1.0, 1.5) * half
        across = rng.uniform(-1.5, 1.5)
        along = rng.uniform(-1.0, 1.0)
        for side in (-0.5, 0.5):
            walls.append(_line(axis, across + side * width, along - length / 2, along + length / 2))
    elif kind == "doorway":
        axis = int(rng.integers(2))
        at = rng.uniform(-2.5, 2.5)
        for a, b in _cut(-half, half, _doors(rng, -half, half, int(rng.integers(1, 3)), door_width)):
            walls.append(_line(axis, at, a, b))
    elif kind == "rooms":
        centre = rng.uniform(-1.5, 1.5, 2)
        for axis in (0, 1):
            at, mid = centre[1 - axis], centre[axis]  # the wall along `axis` runs at the other coordinate
            for lo, hi in ((-half, mid), (mid, half)):
                for a, b in _cut(lo, hi, _doors(rng, lo, hi, 1, door_width)):
                    walls.append(_line(axis, at, a, b))
    elif kind == "segments":
        for _ in range(int(rng.integers(segment_count[0], segment_count[1] + 1))):
            length = rng.uniform(*segment_length)
            angle = rng.uniform(0.0, math.pi)
            d = 0.5 * length * np.array([math.cos(angle), math.sin(angle)])
            c = rng.uniform(-half + 1.0, half - 1.0, 2)
            p, q = np.clip(c - d, -half, half), np.clip(c + d, -half, half)
            walls.append((p[0], p[1], q[0], q[1]))
    else:
        raise ValueError(f"layout kind {kind!r}: use one of {', '.join(KINDS)}")
    return np.array(walls, np.float64).reshape(-1, 4)
