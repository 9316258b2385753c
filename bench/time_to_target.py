"""Time to target: how long a training run took until its policy first reached given figures.

A run trained with ``--snapshot-every N`` keeps its policy every N updates in
``RUN/snapshots/policy_STEP.pt``, each with two clocks, both summed over the sessions of a
resumed run: the trainer's ``wall_time`` (rollouts and updates only, compilation included) and
``elapsed_s`` (from the moment the trainer was made: start-up of the worker processes,
checkpoint writes and recorded evaluation episodes too). This
script evaluates the snapshots in order of steps, each on ``--episodes`` deterministic episodes
(``hamron simulate``'s evaluation, seed ``--seed``), after the run or beside it, and prints the
first that reaches ``--success`` and ``--collision``; the evaluation's own time is not part of
either clock. Targets default to the paper's HAMRON figures (success 0.69, collision 0.25).

Run::

    hamron train --run runs/ttt --snapshot-every 25 ...
    python bench/time_to_target.py runs/ttt [--episodes 100] [--seed 0] [--all] [--every K]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hamron.evaluate import evaluate
from hamron.policy.checkpoint import load_checkpoint_policy, read_checkpoint
from hamron.sim.scenario import Scenario
from hamron.train.ppo import SNAPSHOT_FOLDER


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--success", type=float, default=0.69, help="target: success rate at least this")
    p.add_argument("--collision", type=float, default=0.25, help="target: collision rate at most this")
    p.add_argument("--all", action="store_true", help="evaluate every snapshot, not only up to the first on target")
    p.add_argument("--every", type=int, default=1, help="evaluate only every K-th snapshot (a coarser, faster scan)")
    p.add_argument("--after", type=int, default=0, help="skip the snapshots up to this step (a scan that goes on from an earlier one)")
    args = p.parse_args()
    snaps = sorted(p for p in (args.run / SNAPSHOT_FOLDER).glob("policy_*.pt") if int(p.stem.split("_")[1]) > args.after)
    snaps = snaps[args.every - 1 :: args.every]
    if not snaps:
        raise SystemExit(f"{args.run}: no snapshots (train with --snapshot-every N)")
    print(f"{args.run}: {len(snaps)} snapshots; target success >= {args.success}, collision <= {args.collision};"
          f" {args.episodes} episodes, seed {args.seed}")  # fmt: skip
    print(f"{'step':>11} {'train min':>9} {'elapsed min':>11} {'success':>8} {'collision':>9} {'eval s':>7}")
    hit = None
    for path in snaps:
        data = read_checkpoint(path)
        scenario = Scenario.model_validate(data["scenario"])
        policy = load_checkpoint_policy(path, scenario.sim)
        t0 = time.perf_counter()
        m = evaluate(policy, scenario, episodes=args.episodes, seed=args.seed).summary()
        success, collision = m["success"].mean, m["collision"].mean
        prog = data["progress"]
        train_min, elapsed_min = prog["wall_time"] / 60, prog.get("elapsed_s", data.get("elapsed_s", float("nan"))) / 60
        on_target = success >= args.success and collision <= args.collision
        mark = "  <- first on target" if on_target and hit is None else ""
        print(f"{data['progress']['global_step']:>11,} {train_min:>9.1f} {elapsed_min:>11.1f} {success:>8.3f} {collision:>9.3f} {time.perf_counter() - t0:>7.1f}{mark}", flush=True)
        if on_target and hit is None:
            hit = (data["progress"]["global_step"], train_min, elapsed_min)
            if not args.all:
                break
    if hit is None:
        print("time to target: not reached")
    else:
        print(f"time to target: {hit[2]:.1f} min elapsed ({hit[1]:.1f} min of rollouts and updates), {hit[0]:,} robot-steps")


if __name__ == "__main__":
    main()
