"""Social-navigation metrics per robot-episode, and their aggregate with 95% intervals.

Per robot-episode: outcome (success, collision by kind, timeout), steps, path length and the
number of steps begun within the intrusion distance of a human. The aggregate gives rates with
Wilson intervals, and means with Student-t intervals:

- ``success``, ``collision`` (any kind) and ``collision_{human,robot,obstacle,wall}``, ``timeout``;
- ``intrusion_ratio``: percent of a robot's steps spent intruding, averaged over robot-episodes
  (the paper's Table I reports it in percent);
- ``travel_time`` (s) and ``travel_length`` (m): means over successful robot-episodes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from hamron.sim.state import (
    COLLISION_HUMAN,
    COLLISION_OBSTACLE,
    COLLISION_ROBOT,
    COLLISION_WALL,
    OUTCOME_NAMES,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)

Z95 = 1.959963984540054
COLLISIONS = (COLLISION_HUMAN, COLLISION_ROBOT, COLLISION_OBSTACLE, COLLISION_WALL)


@dataclass
class Metric:
    mean: float
    low: float
    high: float
    n: int

    def __str__(self) -> str:
        if self.n == 0 or math.isnan(self.mean):
            return "n/a"
        return f"{self.mean:.3f} [{self.low:.3f}, {self.high:.3f}]"


def wilson(successes: int, n: int) -> Metric:
    if n == 0:
        return Metric(math.nan, math.nan, math.nan, 0)
    p = successes / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return Metric(p, max(0.0, centre - half), min(1.0, centre + half), n)


def mean_interval(x: np.ndarray) -> Metric:
    n = len(x)
    if n == 0:
        return Metric(math.nan, math.nan, math.nan, 0)
    m = float(np.mean(x))
    if n == 1:
        return Metric(m, math.nan, math.nan, 1)
    from scipy.stats import t as student_t  # imported lazily: only summaries need it

    half = float(student_t.ppf(0.975, n - 1) * np.std(x, ddof=1) / math.sqrt(n))
    return Metric(m, m - half, m + half, n)


@dataclass
class EpisodeLog:
    """Robot-episodes collected from ``StepOut``/``info`` arrays."""

    dt: float
    outcome: list[int] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    length: list[float] = field(default_factory=list)
    intrusions: list[int] = field(default_factory=list)

    def add(self, outcome: np.ndarray, steps: np.ndarray, length: np.ndarray, intrusions: np.ndarray, where: np.ndarray | None = None) -> None:
        ended = outcome != RUNNING
        if where is not None:
            ended &= where
        self.outcome += outcome[ended].astype(int).tolist()
        self.steps += steps[ended].astype(int).tolist()
        self.length += length[ended].astype(float).tolist()
        self.intrusions += intrusions[ended].astype(int).tolist()

    def add_info(self, info: dict, where: np.ndarray | None = None) -> None:
        self.add(info["outcome"], info["ep_steps"], info["ep_length"], info["ep_intrusions"], where)

    def __len__(self) -> int:
        return len(self.outcome)

    def counts(self) -> dict[str, int]:
        """Robot-episodes by outcome (see :func:`outcome_counts`)."""
        return outcome_counts(np.array(self.outcome, int))

    def mean_intrusion_percent(self) -> float:
        """The summary's ``intrusion_ratio`` mean (no interval); nan when the log is empty."""
        if not self.outcome:
            return math.nan
        return float(np.mean(intrusion_percent(np.array(self.intrusions, int), np.array(self.steps, int))))

    def summary(self) -> dict[str, Metric]:
        return summarize(np.array(self.outcome, int), np.array(self.steps, int), np.array(self.length), np.array(self.intrusions, int), self.dt)


def outcome_counts(outcome: np.ndarray) -> dict[str, int]:
    """Robot-episodes by outcome: ``success``, ``collision`` (any kind), ``timeout`` and
    ``collision_{human,robot,obstacle,wall}``; RUNNING entries count in none."""
    out = {
        "success": int((outcome == SUCCESS).sum()),
        "collision": int(np.isin(outcome, COLLISIONS).sum()),
        "timeout": int((outcome == TIMEOUT).sum()),
    }
    for code in COLLISIONS:
        out[OUTCOME_NAMES[code]] = int((outcome == code).sum())
    return out


def intrusion_percent(intrusions: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Percent of each robot-episode's steps spent intruding (0 for an episode of no steps)."""
    return 100.0 * intrusions / np.maximum(steps, 1)


def summarize(outcome: np.ndarray, steps: np.ndarray, length: np.ndarray, intrusions: np.ndarray, dt: float) -> dict[str, Metric]:
    n = len(outcome)
    out = {name: wilson(count, n) for name, count in outcome_counts(outcome).items()}
    ok = outcome == SUCCESS
    out["intrusion_ratio"] = mean_interval(intrusion_percent(intrusions, steps))
    out["travel_time"] = mean_interval(steps[ok] * dt)
    out["travel_length"] = mean_interval(length[ok])
    return out


def finite_or_none(x: float | None) -> float | None:
    """A figure as JSON can hold it: None for a missing, NaN or infinite one."""
    return None if x is None or not math.isfinite(x) else float(x)


def metrics_to_json(metrics: dict[str, Metric]) -> dict[str, dict]:
    return {k: {kk: (None if isinstance(vv, float) and math.isnan(vv) else vv) for kk, vv in asdict(v).items()} for k, v in metrics.items()}


def format_table(metrics: dict[str, Metric], title: str = "") -> str:
    width = max(len(k) for k in metrics)
    lines = [title] if title else []
    lines.append(f"{'metric':<{width}}  mean [95% interval]   n")
    for k, v in metrics.items():
        lines.append(f"{k:<{width}}  {v!s:<22} {v.n}")
    return "\n".join(lines)
