"""End-to-end training throughput: robot-steps per second of IPPO on paper_default, 3 robots.

Simulation + inference + update, measured over a few updates after a warm-up one, with the
default TrainConfig unless overridden. Prints the split between rollout (simulate + infer) and
update. ``--baseline`` times a second configuration in the same process, alternating update by
update (the host's speed drifts by a third from hour to hour, so separate runs compare badly),
and prints the ratio. Run::

    python bench/train_bench.py [--updates 3] [--threads 2] [--num-envs 64] ...
    python bench/train_bench.py --threads 2 --baseline num_envs=32,rollout_steps=64,update_epochs=3,num_minibatches=4
    python bench/train_bench.py --threads 2 --compile both --baseline compile=none   # torch.compile against eager
    python bench/train_bench.py --workers 2 --threads 1 --baseline workers=1,threads=2   # 2 processes against 1
    python bench/train_bench.py --overlap --threads 1 --compile both --baseline overlap=false,threads=2   # rollouts beside the update

Each configuration runs with its own thread count (set on its turn: thread counts are
process-wide); with ``workers`` > 1 its worker processes run beside it, and wait while the other
configuration takes its turn. With ``overlap`` each of its updates ends by waiting for the rollout
collected beside it, on its own clock, so that its rollout process neither runs during the
other configuration's turn nor hands a finished rollout to its next one.

``--compile`` sets ``TrainConfig.compile``; the warm-up update's time, printed, includes the
compilation (inductor caches compiled graphs on disk, so a second run compiles faster than the
first).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer, use_threads

FIELDS = ("num_envs", "rollout_steps", "chunk_len", "update_epochs", "num_minibatches", "threads", "workers")


def parse_overrides(text: str) -> dict[str, object]:
    """'num_envs=32,update_epochs=3' -> TrainConfig field overrides (validated by TrainConfig)."""
    out: dict[str, object] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or key not in TrainConfig.model_fields:
            raise SystemExit(f"--baseline: '{item}' is not FIELD=VALUE with a TrainConfig field")
        out[key] = value
    return out


class Timed:
    """One trainer (with its worker processes, if any) and the time its rollouts and updates
    took, in rank 0 (with workers, rank 0's update includes waiting for the others)."""

    def __init__(self, cfg: TrainConfig, run_dir: str):
        self.tr = Trainer(cfg, run_dir)
        t0 = time.perf_counter()
        self.tr.run_update()  # warm-up: numba's and torch.compile's compilation, allocator
        self.t_warmup = time.perf_counter() - t0
        self.tr.settle()
        self.tr.time_rollout = self.tr.time_update = self.tr.time_collect = 0.0
        self.steps = 0

    def one_update(self) -> None:
        use_threads(self.tr.cfg.threads)  # thread counts are process-wide: each trainer sets its own on its turn
        self.tr.run_update()
        # With overlap, the next rollout is under way: wait for it on this trainer's clock, so
        # that it neither runs on the other's turn nor comes for free on this one's next.
        self.tr.settle()
        self.steps += self.tr.batch_steps

    @property
    def t_col(self) -> float:
        return self.tr.time_rollout

    @property
    def t_up(self) -> float:
        return self.tr.time_update

    @property
    def end_to_end(self) -> float:
        return self.steps / (self.t_col + self.t_up)

    def report(self, label: str) -> None:
        tr = self.tr
        c = tr.cfg
        print(
            f"{label}: {tr.R} robots x {tr.E} envs, T={c.rollout_steps}, epochs={c.update_epochs} x {c.num_minibatches} minibatches,"
            f" {tr.precision} (precision {c.precision}), workers={c.workers} x threads={c.threads}, torch.compile: {c.compile},"
            f" overlap: {c.overlap}; {tr.net.num_parameters():,} parameters"
        )
        print(f"  warm-up update (compilation included): {self.t_warmup:.1f} s")
        if c.overlap:  # the learner's rollout time is its wait for the rollout process
            print(
                f"  rollout in its own process: {self.steps / tr.time_collect:,.0f} robot-steps/s;"
                f" the update waited {self.t_col / self.steps * tr.batch_steps * 1e3:.0f} ms an update for it   update: {self.steps / self.t_up:,.0f} robot-steps/s"
            )
        else:
            print(f"  rollout (simulate + infer): {self.steps / self.t_col:,.0f} robot-steps/s   update: {self.steps / self.t_up:,.0f} robot-steps/s")
        print(f"  end-to-end: {self.end_to_end:,.0f} robot-steps/s (target >= 12,000)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--robots", type=int, default=3)
    for name in FIELDS:
        p.add_argument("--" + name.replace("_", "-"), type=int, default=None)
    p.add_argument("--precision", default=None)
    p.add_argument("--arch", default=None, help="policy network: hamron, lidar_nav or height (TrainConfig.arch)")
    p.add_argument("--baseline", default=None, help="FIELD=VALUE,... : a second configuration (the first's settings plus these), timed alternately")
    p.add_argument("--compile", default=None, help="torch.compile: none, inference, update or both (TrainConfig.compile)")
    p.add_argument("--overlap", action="store_true", help="collect rollouts in a second process beside the update (TrainConfig.overlap)")
    args = p.parse_args()
    over = {k: getattr(args, k) for k in (*FIELDS, "precision", "compile", "arch") if getattr(args, k) is not None}
    over |= {"overlap": True} if args.overlap else {}
    cfg = TrainConfig(robots=args.robots, total_steps=10**9, **over)
    base_cfg = None if args.baseline is None else TrainConfig.model_validate(cfg.model_dump() | parse_overrides(args.baseline))
    with tempfile.TemporaryDirectory() as tmp:
        runs = {"this": Timed(cfg, os.path.join(tmp, "a"))}
        if base_cfg is not None:
            runs["baseline"] = Timed(base_cfg, os.path.join(tmp, "b"))
        try:
            for _ in range(args.updates):
                for timed in runs.values():
                    timed.one_update()
        finally:
            for timed in runs.values():
                timed.tr.close()
    print(f"paper_default; load {os.getloadavg()[0]:.2f}")
    for label, timed in runs.items():
        timed.report(label)
    if "baseline" in runs:
        print(f"end-to-end ratio this / baseline: {runs['this'].end_to_end / runs['baseline'].end_to_end:.2f}x")


if __name__ == "__main__":
    main()
