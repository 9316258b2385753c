"""``hamron table1``: the paper's Table I rebuilt from committed checkpoints, every figure with its
95% interval over training seeds and the paper's figure beside it.

The rows are the paper's: LiDAR-Nav, HEIGHT and HAMRON trained with one robot, HAMRON trained
with three (MARL); each was trained with 3 seeds (``sweeps/table1.toml``), and each seed's
checkpoint lives in ``CHECKPOINTS/{row}_s{seed}/`` (``hamron export`` writes them from the runs).
Every checkpoint is evaluated on ``paper_default`` in the paper's two settings, one robot (with
15 humans and 15 obstacles) and three robots, on the same episodes (one evaluation seed, one
episode count). A figure is the mean over the three seeds of the seed's mean over its
robot-episodes, with a Student-t 95% interval over the seeds (wide with 3 seeds: it says how much
a training seed moves the figure, not how well 100 episodes measure one policy; clipped to the
figure's range).

Evaluations run in worker processes (``--jobs``), one per (checkpoint, setting), each on one thread.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

SCENARIO = "paper_default"
SEEDS = (0, 1, 2)
SETTINGS = {"single": 1, "multi": 3}  # setting -> robots at test
SETTING_TITLES = {"single": "Single-robot setting (1 robot, 15 humans, 15 obstacles)", "multi": "Multi-robot setting (3 robots, 15 humans, 15 obstacles)"}
# Our figures, in the table's order, and the paper's column each is compared with. The paper's
# intrusion ratio and travel length have two readings here (sim/metrics.py: the distance and the
# prediction intrusion; the length over successes and over all robot-episodes): both are shown.
METRICS = {
    "success": "success",
    "collision": "collision",
    "timeout": "timeout",
    "intrusion_ratio": "intrusion",
    "intrusion_ratio_pred": "intrusion",
    "travel_time": "travel_time",
    "travel_length": "travel_length",
    "travel_length_all": "travel_length",
}
HEADINGS = {
    "success": "Success ↑",
    "collision": "Collision ↓",
    "timeout": "Timeout ↓",
    "intrusion_ratio": "Intrusion % (distance)",
    "intrusion_ratio_pred": "Intrusion % (prediction)",
    "travel_time": "Travel time (s)",
    "travel_length": "Travel length (m, successes)",
    "travel_length_all": "Travel length (m, all)",
}
RATES = frozenset({"success", "collision", "timeout"})


@dataclass(frozen=True)
class Row:
    key: str  # checkpoint folders {key}_s{seed}
    label: str
    trained_robots: int
    paper: dict[str, tuple[float, ...] | None]  # setting -> the paper's (success, collision, timeout, intrusion, time, length)


PAPER_COLUMNS = ("success", "collision", "timeout", "intrusion", "travel_time", "travel_length")
ROWS = (
    Row("lidar_nav_1r", "LiDAR-Nav", 1, {"single": (0.60, 0.22, 0.17, 19.64, 13.77, 14.50), "multi": (0.51, 0.28, 0.21, 13.06, 14.13, 15.00)}),
    Row("height_1r", "HEIGHT", 1, {"single": (0.64, 0.20, 0.16, 15.22, 13.51, 13.88), "multi": (0.56, 0.33, 0.11, 13.41, 12.72, 12.40)}),
    Row("hamron_1r", "HAMRON (trained with 1 robot)", 1, {"single": (0.67, 0.28, 0.05, 19.78, 12.26, 11.80), "multi": (0.62, 0.33, 0.05, 15.51, 12.25, 11.93)}),
    Row("hamron_3r", "HAMRON (trained with 3 robots, MARL)", 3, {"single": None, "multi": (0.69, 0.25, 0.05, 15.75, 12.25, 12.03)}),
)


def checkpoint_dir(root: Path, row: Row, seed: int) -> Path:
    return Path(root) / f"{row.key}_s{seed}"


def paper_figure(row: Row, setting: str, metric: str) -> float | None:
    figures = row.paper[setting]
    return None if figures is None else figures[PAPER_COLUMNS.index(METRICS[metric])]


# ------------------------------------------------------------------------- evaluation
def evaluate_checkpoint(path: str, robots: int, episodes: int, seed: int) -> dict[str, Any]:
    """One checkpoint on ``paper_default`` with ``robots`` robots: the mean of every metric over
    its robot-episodes (None where there is none, e.g. travel time without a success)."""
    from hamron.evaluate import evaluate
    from hamron.policy.registry import load_policy
    from hamron.sim.metrics import finite_or_none
    from hamron.sim.scenario import load_scenario

    sc = load_scenario(SCENARIO).with_robots(robots)
    policy = load_policy(path, sc.sim)
    t0 = time.perf_counter()
    summary = evaluate(policy, sc, episodes=episodes, seed=seed).summary()
    return {
        "checkpoint": path,
        "robot_episodes": summary["success"].n,
        "wall_time_s": round(time.perf_counter() - t0, 2),
        "metrics": {m: finite_or_none(summary[m].mean) for m in METRICS},
    }


def _one_thread() -> None:
    from hamron.train.ppo import use_threads

    use_threads(1)


def seed_interval(values: list[float | None], metric: str) -> dict[str, float | int | None]:
    """Mean of the seeds' figures with a Student-t 95% interval (None where no seed has one),
    clipped to the figure's range (a rate to [0, 1], the others to >= 0: with 2 seeds the t
    interval is 12.7 standard errors wide and would leave it)."""
    import numpy as np

    from hamron.sim.metrics import finite_or_none, mean_interval

    have = np.array([v for v in values if v is not None], dtype=float)
    m = mean_interval(have)
    top = 1.0 if metric in RATES else math.inf
    clip = lambda x: None if x is None else min(max(x, 0.0), top)  # noqa: E731
    return {"mean": finite_or_none(m.mean), "low": clip(finite_or_none(m.low)), "high": clip(finite_or_none(m.high)), "seeds": m.n}


def build_table(
    root: Path, episodes: int = 100, seed: int = 0, jobs: int = 1, partial: bool = False, log=print
) -> dict[str, Any]:
    """Evaluate every row's checkpoints in both settings; the JSON-able result (see
    :func:`render_markdown`). Missing checkpoints are a ValueError naming them, unless
    ``partial``: then their rows say so and the others are filled."""
    root = Path(root)
    wanted = [(row, s) for row in ROWS for s in SEEDS]
    missing = [str(checkpoint_dir(root, row, s)) for row, s in wanted if not checkpoint_dir(root, row, s).is_dir()]
    if missing and not partial:
        raise ValueError(f"checkpoints missing: {', '.join(missing)} (train them with `hamron sweep sweeps/table1.toml`, export with `hamron export`)")
    jobs_list = [
        (row, s, setting)
        for row, s in wanted
        if checkpoint_dir(root, row, s).is_dir()
        for setting in SETTINGS
    ]
    t0 = time.perf_counter()
    results: dict[tuple[str, int, str], dict[str, Any]] = {}
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=get_context("spawn"), initializer=_one_thread) as pool:
        futures = {
            (row.key, s, setting): pool.submit(evaluate_checkpoint, str(checkpoint_dir(root, row, s)), SETTINGS[setting], episodes, seed)
            for row, s, setting in jobs_list
        }
        for key, fut in futures.items():
            results[key] = fut.result()
            r = results[key]
            log(f"  {key[0]} seed {key[1]}, {key[2]}: success {r['metrics']['success']:.3f}, collision {r['metrics']['collision']:.3f} ({r['wall_time_s']:.0f} s)")
    table: dict[str, Any] = {}
    for setting in SETTINGS:
        rows = {}
        for row in ROWS:
            per_seed = {s: results[(row.key, s, setting)] for s in SEEDS if (row.key, s, setting) in results}
            rows[row.key] = {
                "label": row.label,
                "trained_robots": row.trained_robots,
                "seeds": {str(s): r for s, r in per_seed.items()},
                "figures": {m: seed_interval([r["metrics"][m] for r in per_seed.values()], m) for m in METRICS} if per_seed else None,
                "paper": {m: paper_figure(row, setting, m) for m in METRICS},
            }
        table[setting] = {"robots": SETTINGS[setting], "title": SETTING_TITLES[setting], "rows": rows}
    return {
        "scenario": SCENARIO,
        "episodes": episodes,
        "seed": seed,
        "training_seeds": list(SEEDS),
        "checkpoints": str(root),
        "evaluation_wall_time_s": round(time.perf_counter() - t0, 1),
        "settings": table,
    }


# --------------------------------------------------------------------------- rendering
def _figure(f: dict[str, Any] | None, metric: str) -> str:
    if f is None or f["mean"] is None:
        return "n/a"
    digits = 2 if metric in RATES else 1
    if f["low"] is None:  # one seed only
        return f"{f['mean']:.{digits}f}"
    return f"{f['mean']:.{digits}f} [{f['low']:.{digits}f}, {f['high']:.{digits}f}]"


def _paper(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}"


def render_markdown(result: dict[str, Any], command: str = "") -> str:
    """Two tables (the paper's two blocks): per row our figures (mean over seeds [95% interval])
    and, beneath them, the paper's."""
    lines = ["# Table I, rebuilt", ""]
    if command:
        lines += [f"Made by `{command}`.", ""]
    lines += [
        f"Every checkpoint evaluated on `{result['scenario']}` for {result['episodes']} episodes with evaluation seed {result['seed']};"
        f" a figure is the mean over training seeds {', '.join(map(str, result['training_seeds']))} [Student-t 95% interval over the seeds];"
        " the paper's figure is in the row beneath. The paper has one intrusion ratio and one travel length: both of our readings are"
        " compared with it (docs/design.md, metrics).",
        "",
    ]
    for setting in result["settings"].values():
        lines += [f"## {setting['title']}", ""]
        lines.append("| Method | Trained with | " + " | ".join(HEADINGS[m] for m in METRICS) + " |")
        lines.append("|---|---|" + "---|" * len(METRICS))
        for row in setting["rows"].values():
            trained = f"{row['trained_robots']} robot{'s' if row['trained_robots'] > 1 else ''}"
            figs = row["figures"]
            if figs is None:
                cells = ["not trained yet"] + [""] * (len(METRICS) - 1)
            else:
                n = max(f["seeds"] for f in figs.values())
                cells = [_figure(figs[m], m) for m in METRICS]
                trained += f", {n} seed{'s' if n != 1 else ''}"
            lines.append(f"| {row['label']} | {trained} | " + " | ".join(cells) + " |")
            if any(v is not None for v in row["paper"].values()):
                lines.append("| *paper* | | " + " | ".join(_paper(row["paper"][m]) for m in METRICS) + " |")
        lines.append("")
    return "\n".join(lines)


# -------------------------------------------------------------------------------- CLI
def add_table1_parser(sub) -> None:
    p = sub.add_parser("table1", help="rebuild the paper's Table I from the committed checkpoints (markdown and JSON)")
    p.add_argument("--checkpoints", type=Path, default=Path("checkpoints/table1"), help="folder of the {row}_s{seed} checkpoints (default: checkpoints/table1)")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes per checkpoint and setting")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (the same for every row)")
    p.add_argument("--out", type=Path, default=Path("docs/table1.md"), help="markdown file to write")
    p.add_argument("--json", type=Path, default=None, help="also write every evaluation and figure to this JSON file")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="evaluations at once, one process each (default: the CPU count)")
    p.add_argument("--partial", action="store_true", help="mark rows whose checkpoints are missing instead of refusing")
    p.set_defaults(func=cmd_table1)


def cmd_table1(args: argparse.Namespace) -> int:
    from hamron.files import write_report

    if args.episodes < 1:
        print("hamron table1: error: --episodes must be at least 1", file=sys.stderr)
        return 2
    command = f"hamron table1 --checkpoints {args.checkpoints} --episodes {args.episodes} --seed {args.seed} --out {args.out}"
    command += (f" --json {args.json}" if args.json else "") + (" --partial" if args.partial else "")
    try:
        result = build_table(args.checkpoints, args.episodes, args.seed, args.jobs, args.partial)
    except ValueError as e:
        print(f"hamron table1: error: {e}", file=sys.stderr)
        return 2
    result["command"] = command
    text = render_markdown(result, command)
    print(text)
    write_report(text, result, args.out, args.json)
    print(f"wrote {args.out}" + (f" and {args.json}" if args.json else "") + f" ({result['evaluation_wall_time_s']:.0f} s of evaluation)")
    return 0
