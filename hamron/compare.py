"""``hamron compare``: several policies on several scenarios, one table.

Each (policy, scenario) pair is evaluated as ``hamron simulate`` does (``hamron.evaluate``: the
same episodes for every policy, the evaluation seed given per scenario or by ``--seed``), in
worker processes on one thread each. A policy spec is a ``load_policy`` name or path, with
``+waypoints`` to run it with the global planner on (a checkpoint trained with waypoints runs
with them anyway); a scenario spec is a name or file, with ``@SEED`` for its own evaluation
seed (procedural layouts are evaluated on seeds no training run used). A cell is success /
collision with their 95% Wilson intervals over the robot-episodes.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

SUFFIX = "+waypoints"
FIGURES = ("success", "collision", "timeout", "collision_wall", "collision_human")


def parse_policy(spec: str) -> tuple[str, bool]:
    """``NAME[+waypoints]`` -> (name, waypoints)."""
    return (spec[: -len(SUFFIX)], True) if spec.endswith(SUFFIX) else (spec, False)


def parse_scenario(spec: str, seed: int) -> tuple[str, int]:
    """``NAME[@SEED]`` -> (name, evaluation seed)."""
    name, _, own = spec.partition("@")
    if not own:
        return name, seed
    if not own.isdigit():
        raise ValueError(f"scenario {spec!r}: the part after '@' must be an evaluation seed (digits)")
    return name, int(own)


def evaluate_pair(policy_spec: str, scenario_spec: str, robots: int | None, episodes: int, seed: int) -> dict[str, Any]:
    """One policy on one scenario: every figure's mean and interval, and whether it planned."""
    from hamron.evaluate import evaluate
    from hamron.policy.base import scenario_for
    from hamron.policy.registry import load_policy
    from hamron.sim.metrics import finite_or_none
    from hamron.sim.scenario import load_scenario

    name, waypoints = parse_policy(policy_spec)
    scenario_name, eval_seed = parse_scenario(scenario_spec, seed)
    sc = load_scenario(scenario_name)
    if robots is not None:
        sc = sc.with_robots(robots)
    if waypoints:
        sc = sc.with_planner(sc.sim.planner.model_copy(update={"enabled": True}))
    policy = load_policy(name, sc.sim)
    sc = scenario_for(policy, sc)
    t0 = time.perf_counter()
    summary = evaluate(policy, sc, episodes=episodes, seed=eval_seed).summary()
    return {
        "policy": policy_spec,
        "scenario": scenario_name,
        "seed": eval_seed,
        "waypoints": sc.sim.planner.enabled,
        "trained_with_waypoints": policy.planner is not None,
        "robot_episodes": summary["success"].n,
        "wall_time_s": round(time.perf_counter() - t0, 2),
        "figures": {
            m: {"mean": finite_or_none(summary[m].mean), "low": finite_or_none(summary[m].low), "high": finite_or_none(summary[m].high)}
            for m in FIGURES
        },
    }


def _one_thread() -> None:
    from hamron.train.ppo import use_threads

    use_threads(1)


def compare(policies: list[str], scenarios: list[str], robots: int | None, episodes: int, seed: int, jobs: int, log=print) -> dict[str, Any]:
    """Every policy on every scenario; the JSON-able result (see :func:`render_markdown`)."""
    for s in scenarios:
        parse_scenario(s, seed)  # refuse a bad seed before any work
    t0 = time.perf_counter()
    cells: dict[str, dict[str, Any]] = {p: {} for p in policies}
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=get_context("spawn"), initializer=_one_thread) as pool:
        futures = {(p, s): pool.submit(evaluate_pair, p, s, robots, episodes, seed) for p in policies for s in scenarios}
        for (p, s), fut in futures.items():
            r = fut.result()
            cells[p][s] = r
            f = r["figures"]
            log(f"  {p} on {s}: success {f['success']['mean']:.3f}, collision {f['collision']['mean']:.3f} ({r['wall_time_s']:.0f} s)")
    return {
        "policies": policies, "scenarios": scenarios, "robots": robots, "episodes": episodes, "seed": seed,
        "evaluation_wall_time_s": round(time.perf_counter() - t0, 1), "cells": cells,
    }  # fmt: skip


def _cell(f: dict[str, Any]) -> str:
    def one(m: str) -> str:
        x = f[m]
        return "n/a" if x["mean"] is None else f"{x['mean']:.2f} [{x['low']:.2f}, {x['high']:.2f}]"

    return f"{one('success')} / {one('collision')}"


def render_markdown(result: dict[str, Any], command: str = "") -> str:
    lines = ["# Policies across scenarios", ""]
    if command:
        lines += [f"Made by `{command}`.", ""]
    lines += [
        f"Success / collision [95% Wilson intervals over the robot-episodes], {result['episodes']} episodes per scenario;"
        " evaluation seed in the column heading. `+waypoints`: run with the global planner on; a policy trained with it always is,"
        " and a scenario file may turn it on for every policy (`procedural` does).",
        "",
    ]
    heads = [f"{s.partition('@')[0]} (seed {parse_scenario(s, result['seed'])[1]})" for s in result["scenarios"]]
    lines.append("| Policy | " + " | ".join(heads) + " |")
    lines.append("|---|" + "---|" * len(heads))
    for p in result["policies"]:
        row = result["cells"][p]
        trained = any(row[s].get("trained_with_waypoints") for s in result["scenarios"])
        label = f"{p} (trained with waypoints)" if trained else p
        lines.append(f"| {label} | " + " | ".join(_cell(row[s]["figures"]) for s in result["scenarios"]) + " |")
    return "\n".join(lines) + "\n"


def add_compare_parser(sub) -> None:
    p = sub.add_parser("compare", help="evaluate several policies on several scenarios into one table (markdown and JSON)")
    p.add_argument("--policy", action="append", required=True, help="a policy (load_policy name or path), NAME+waypoints to plan for it; repeat")
    p.add_argument("--scenario", action="append", required=True, help="a scenario name or file, NAME@SEED for its own evaluation seed; repeat")
    p.add_argument("--robots", type=int, default=None, help="robots in every scenario (default: each scenario's)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per policy and scenario")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed of the scenarios without @SEED")
    p.add_argument("--out", type=Path, default=None, help="also write the markdown table here")
    p.add_argument("--json", type=Path, default=None, help="also write every figure to this JSON file")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="evaluations at once, one process each (default: the CPU count)")
    p.set_defaults(func=cmd_compare)


def cmd_compare(args: argparse.Namespace) -> int:
    from hamron.files import write_report

    if args.episodes < 1:
        print("hamron compare: error: --episodes must be at least 1", file=sys.stderr)
        return 2
    command = "hamron compare " + " ".join([*(f"--policy {p}" for p in args.policy), *(f"--scenario {s}" for s in args.scenario)])
    command += (f" --robots {args.robots}" if args.robots else "") + f" --episodes {args.episodes} --seed {args.seed}"
    try:
        result = compare(args.policy, args.scenario, args.robots, args.episodes, args.seed, args.jobs, log=lambda m: print(m, file=sys.stderr))
    except ValueError as e:
        print(f"hamron compare: error: {e}", file=sys.stderr)
        return 2
    result["command"] = command
    text = render_markdown(result, command)
    print(text)
    write_report(text, result, args.out, args.json)
    return 0
