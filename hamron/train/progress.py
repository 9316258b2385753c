"""A run's progress as a file: ``runs/NAME/progress.json``, rewritten atomically after every
update, so that other programs (the sandbox, scripts, a shell loop) follow a run without parsing
its progress bar. ``hamron train`` writes it however it was started.

The figures are this session's (a resumed run starts a new session): ``sps`` is the last update's
robot-steps per second, ``sps_mean`` the session's, and the success and collision rates are means
over the last :data:`WINDOW` updates of the training episodes' per-update rates. ``history``
holds ``[step, success_rate, collision_rate]`` of the whole run (earlier sessions' too, read back
from the file on resume), thinned to at most :data:`HISTORY_POINTS` points, for a small plot.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

from hamron.files import atomic_write_text
from hamron.sim.metrics import finite_or_none

PROGRESS_FILE = "progress.json"
WINDOW = 10  # updates the rates are averaged over
HISTORY_POINTS = 200  # most points kept in ``history`` (every other one is dropped when full)

Status = Literal["running", "stopped", "finished", "failed"]


class Progress(BaseModel):
    status: Status = Field(description="running; stopped (a signal or a stop request: resumable); finished; failed (see train.log)")
    step: int = Field(description="Robot-steps trained so far")
    total_steps: int = Field(description="The run's budget in robot-steps (as rounded to whole updates)")
    update: int
    num_updates: int
    sps: float | None = Field(description="Robot-steps per second of the last update")
    sps_mean: float | None = Field(description="Robot-steps per second over this session")
    success_rate: float | None = Field(description=f"Mean training success rate over the last {WINDOW} updates")
    collision_rate: float | None = Field(description=f"Mean training collision rate over the last {WINDOW} updates")
    losses: dict[str, float | None] = Field(description="The last update's losses (losses/...)")
    eta_s: float | None = Field(description="Seconds to the budget at this session's mean speed")
    last_checkpoint_step: int | None = Field(description="Step of the newest training checkpoint on disk")
    pid: int
    updated_at: float = Field(description="When this file was written (s since the epoch)")
    history: list[tuple[int, float | None, float | None]] = Field(
        default_factory=list, description=f"[step, success_rate, collision_rate] over the run, at most {HISTORY_POINTS} points"
    )
    history_stride: int = Field(1, description="Updates between two points of history")


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


class ProgressWriter:
    """Keeps the rate window of one training session and writes ``progress.json``."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / PROGRESS_FILE
        self.success: deque[float] = deque(maxlen=WINDOW)
        self.collision: deque[float] = deque(maxlen=WINDOW)
        self.session_steps = 0
        self.session_time = 0.0
        self.last_stats: dict[str, float] = {}
        self.history: list[tuple[int, float | None, float | None]] = []
        self.stride = 1  # updates per history point; doubles whenever the history is thinned
        self.updates_seen = 0
        earlier = _read_or_none(self.path)
        if earlier is not None:  # a resumed run: keep its curve
            self.history = list(earlier.history)
            self.stride = max(1, earlier.history_stride)

    def add_update(self, stats: dict[str, float], steps: int, seconds: float) -> None:
        """Count one update: its ``stats`` (the trainer's charts/ and losses/ figures)."""
        self.success.append(stats.get("charts/success_rate", math.nan))
        self.collision.append(stats.get("charts/collision_rate", math.nan))
        self.session_steps += steps
        self.session_time += seconds
        self.last_stats = stats
        self.updates_seen += 1

    def _record(self, step: int) -> None:
        while self.history and self.history[-1][0] > step:  # resumed from a checkpoint older than the file
            self.history.pop()
        if self.updates_seen == 0 or self.updates_seen % self.stride or (self.history and self.history[-1][0] == step):
            return
        self.history.append((step, finite_or_none(_mean(self.success)), finite_or_none(_mean(self.collision))))
        if len(self.history) > HISTORY_POINTS:
            self.history = self.history[1::2]
            self.stride *= 2

    def write(self, status: Status, step: int, total_steps: int, update: int, num_updates: int, last_checkpoint_step: int | None) -> Progress:
        self._record(step)
        sps_mean = self.session_steps / self.session_time if self.session_time > 0 else None
        progress = Progress(
            status=status, step=step, total_steps=total_steps, update=update, num_updates=num_updates,
            sps=finite_or_none(self.last_stats.get("charts/SPS")), sps_mean=finite_or_none(sps_mean),
            success_rate=finite_or_none(_mean(self.success)), collision_rate=finite_or_none(_mean(self.collision)),
            losses={k: finite_or_none(v) for k, v in self.last_stats.items() if k.startswith("losses/")},
            eta_s=None if not sps_mean else max(total_steps - step, 0) / sps_mean,
            last_checkpoint_step=last_checkpoint_step, pid=os.getpid(), updated_at=time.time(),
            history=self.history, history_stride=self.stride,
        )  # fmt: skip
        atomic_write_text(self.path, progress.model_dump_json(indent=2) + "\n")
        return progress


def read_progress(run_dir: Path) -> Progress | None:
    """The run's last written progress, or None when it has written none yet."""
    path = Path(run_dir) / PROGRESS_FILE
    if not path.is_file():
        return None
    return Progress.model_validate_json(path.read_text())


def _read_or_none(path: Path) -> Progress | None:
    """The progress in ``path``, or None when there is none or it cannot be read (an older
    format, a file edited by hand: the curve then starts again)."""
    try:
        return Progress.model_validate_json(path.read_text())
    except (OSError, ValueError):
        return None
