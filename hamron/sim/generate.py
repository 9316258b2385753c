"""Placement constants and errors shared by the spawn kernels (``hamron/sim/spawn.py``).

Placement is rejection sampling: candidates are drawn one at a time from the caller's
``np.random.Generator`` inside compiled kernels, and checked against the world. An impossible
request raises :class:`GenerationError` after a bounded number of tries instead of hanging.
"""

from __future__ import annotations

import numpy as np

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
