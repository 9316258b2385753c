"""A run's progress as a file: ``runs/NAME/progress.json``, rewritten atomically after every
update, so that other programs (the sandbox, scripts, a shell loop) follow a run without parsing
its progress bar. ``hamron train`` writes it however it was started.

The figures are this session's (a resumed run starts a new session): ``sps`` is the last update's
robot-steps per second, ``sps_mean`` the session's, and the success and collision rates are means
over the last :data:`WINDOW` updates of the training episodes' per-update rates.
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

    def add_update(self, stats: dict[str, float], steps: int, seconds: float) -> None:
        """Count one update: its ``stats`` (the trainer's charts/ and losses/ figures)."""
        self.success.append(stats.get("charts/success_rate", math.nan))
        self.collision.append(stats.get("charts/collision_rate", math.nan))
        self.session_steps += steps
        self.session_time += seconds
        self.last_stats = stats

    def write(self, status: Status, step: int, total_steps: int, update: int, num_updates: int, last_checkpoint_step: int | None) -> Progress:
        sps_mean = self.session_steps / self.session_time if self.session_time > 0 else None
        progress = Progress(
            status=status, step=step, total_steps=total_steps, update=update, num_updates=num_updates,
            sps=finite_or_none(self.last_stats.get("charts/SPS")), sps_mean=finite_or_none(sps_mean),
            success_rate=finite_or_none(_mean(self.success)), collision_rate=finite_or_none(_mean(self.collision)),
            losses={k: finite_or_none(v) for k, v in self.last_stats.items() if k.startswith("losses/")},
            eta_s=None if not sps_mean else max(total_steps - step, 0) / sps_mean,
            last_checkpoint_step=last_checkpoint_step, pid=os.getpid(), updated_at=time.time(),
        )  # fmt: skip
        atomic_write_text(self.path, progress.model_dump_json(indent=2) + "\n")
        return progress


def read_progress(run_dir: Path) -> Progress | None:
    """The run's last written progress, or None when it has written none yet."""
    path = Path(run_dir) / PROGRESS_FILE
    if not path.is_file():
        return None
    return Progress.model_validate_json(path.read_text())
