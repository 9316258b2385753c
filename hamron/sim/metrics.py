"""Social-navigation metrics per robot-episode, and their aggregate with 95% intervals.

Per robot-episode: outcome (success, collision by kind, timeout), steps, path length, and two
counts of intruding steps, each step judged by the state it began from (the state after the
robot-episode's last step is not judged):

- *intrusions*: steps begun with the robot's surface within the intrusion distance (0.25 m) of
  some human's, every human counted whether the robot detects it or not (the paper's sentence on
  Table I, CrowdNav-HEIGHT's test code);
- *predicted intrusions*: steps begun with the robot's disc overlapping the k-th constant-velocity
  predicted disc of some human it detects, for some k = 1..5 (CrowdNav++'s intrusion, where the
  paper's prediction reward, eq. 2, comes from: the very test r_pred makes; other robots'
  predictions do not count).

The aggregate gives rates with Wilson intervals and means with Student-t intervals; every mean
is over robot-episodes, each episode weighing one (not pooled over steps):

- ``success``, ``collision`` (any kind) and ``collision_{human,robot,obstacle,wall}``, ``timeout``;
- ``intrusion_ratio`` and ``intrusion_ratio_pred``: percent of a robot-episode's steps that are
  intrusions, and predicted intrusions, over all robot-episodes (Table I reports percent);
- ``travel_time`` (s) and ``travel_length`` (m): over successful robot-episodes;
- ``travel_length_all`` (m): over all robot-episodes (CrowdNav++ and HEIGHT average the path
  length over every episode and the time over successes).

:func:`samples` gives the values each mean averages; :meth:`EpisodeLog.summary` (what ``hamron
simulate`` prints) and :meth:`EpisodeLog.means` (the sandbox's live totals) both read it.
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
RATES = ("success", "collision", "timeout", *(OUTCOME_NAMES[c] for c in COLLISIONS))  # Wilson intervals
INFO_KEYS = ("outcome", "ep_steps", "ep_length", "ep_intrusions", "ep_intrusions_pred")  # EpisodeLog.add's order
MEANS = ("intrusion_ratio", "intrusion_ratio_pred", "travel_time", "travel_length", "travel_length_all")  # Student-t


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
    intrusions_pred: list[int] = field(default_factory=list)

    def add(
        self,
        outcome: np.ndarray,
        steps: np.ndarray,
        length: np.ndarray,
        intrusions: np.ndarray,
        intrusions_pred: np.ndarray,
        where: np.ndarray | None = None,
    ) -> None:
        """The robot-episodes that ended (``outcome != RUNNING``, and ``where`` if given) from
        same-shaped arrays: ``StepOut``'s outcome, ep_steps, ep_length, ep_intrusions and
        ep_intrusions_pred."""
        ended = outcome != RUNNING
        if where is not None:
            ended &= where
        self.outcome += outcome[ended].astype(int).tolist()
        self.steps += steps[ended].astype(int).tolist()
        self.length += length[ended].astype(float).tolist()
        self.intrusions += intrusions[ended].astype(int).tolist()
        self.intrusions_pred += intrusions_pred[ended].astype(int).tolist()

    def add_info(self, info: dict, where: np.ndarray | None = None) -> None:
        """The robot-episodes that ended in one ``VectorEnv.step``'s ``info``."""
        self.add(*(info[k] for k in INFO_KEYS), where)

    def __len__(self) -> int:
        return len(self.outcome)

    def counts(self) -> dict[str, int]:
        """Robot-episodes by outcome (see :func:`outcome_counts`)."""
        return outcome_counts(np.array(self.outcome, int))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(outcome, steps, length, intrusions, intrusions_pred) as arrays [n]."""
        return (
            np.array(self.outcome, int), np.array(self.steps, int), np.array(self.length, float),
            np.array(self.intrusions, int), np.array(self.intrusions_pred, int),
        )  # fmt: skip

    def means(self) -> dict[str, float]:
        """The summary's means (``MEANS``) without intervals, cheap enough for every frame; nan for
        a mean over nothing."""
        return {k: float(np.mean(v)) if len(v) else math.nan for k, v in samples(*self.arrays(), self.dt).items()}

    def summary(self) -> dict[str, Metric]:
        return summarize(*self.arrays(), self.dt)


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


def samples(outcome: np.ndarray, steps: np.ndarray, length: np.ndarray, intrusions: np.ndarray, intrusions_pred: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The per-robot-episode values each mean figure (``MEANS``) averages: arrays [n] or, for
    the figures over successes only, [successes]."""
    ok = outcome == SUCCESS
    return {
        "intrusion_ratio": intrusion_percent(intrusions, steps),
        "intrusion_ratio_pred": intrusion_percent(intrusions_pred, steps),
        "travel_time": steps[ok] * dt,
        "travel_length": length[ok],
        "travel_length_all": length.astype(float),
    }


def summarize(outcome: np.ndarray, steps: np.ndarray, length: np.ndarray, intrusions: np.ndarray, intrusions_pred: np.ndarray, dt: float) -> dict[str, Metric]:
    """Every figure (``RATES`` then ``MEANS``) of robot-episodes given as arrays [n]."""
    n = len(outcome)
    out = {name: wilson(count, n) for name, count in outcome_counts(outcome).items()}
    out.update(
        {name: mean_interval(x) for name, x in samples(outcome, steps, length, intrusions, intrusions_pred, dt).items()}
    )
    return out


def finite_or_none(x: float | None) -> float | None:
    """A figure as JSON can hold it: None for a missing, NaN or infinite one."""
    return None if x is None or not math.isfinite(x) else float(x)


def metrics_to_json(metrics: dict[str, Metric]) -> dict[str, dict]:
    return {
        k: {kk: (None if isinstance(vv, float) and math.isnan(vv) else vv) for kk, vv in asdict(v).items()}
        for k, v in metrics.items()
    }


def format_table(metrics: dict[str, Metric], title: str = "") -> str:
    width = max(len(k) for k in metrics)
    lines = [title] if title else []
    lines.append(f"{'metric':<{width}}  mean [95% interval]   n")
    for k, v in metrics.items():
        lines.append(f"{k:<{width}}  {v!s:<22} {v.n}")
    return "\n".join(lines)
