"""End-to-end training throughput: robot-steps per second of IPPO on paper_default, 3 robots.

Simulation + inference + update, measured over a few updates after a warm-up one, with the
default TrainConfig unless overridden. Prints the split between rollout (simulate + infer) and
update. Run: ``python bench/train_bench.py [--updates 3] [--num-envs 32] [--threads 1] ...``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--robots", type=int, default=3)
    for name in ("num_envs", "rollout_steps", "chunk_len", "update_epochs", "num_minibatches", "threads"):
        p.add_argument("--" + name.replace("_", "-"), type=int, default=None)
    p.add_argument("--precision", default=None)
    args = p.parse_args()
    over = {k: v for k, v in vars(args).items() if k not in ("updates", "robots") and v is not None}
    cfg = TrainConfig(robots=args.robots, total_steps=10**9, **over)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, tmp)
        tr.collect()
        tr.learn()  # warm-up: compilation, allocator
        t_col = t_up = 0.0
        for _ in range(args.updates):
            t0 = time.perf_counter()
            tr.collect()
            t1 = time.perf_counter()
            tr.learn()
            t2 = time.perf_counter()
            t_col += t1 - t0
            t_up += t2 - t1
    n = args.updates * tr.batch_steps
    print(
        f"paper_default, {tr.R} robots x {tr.E} envs, T={cfg.rollout_steps}, epochs={cfg.update_epochs},"
        f" {cfg.precision}, threads={cfg.threads}; {tr.net.num_parameters():,} parameters; load {os.getloadavg()[0]:.2f}"
    )
    print(f"rollout (simulate + infer): {n / t_col:,.0f} robot-steps/s   update: {n / t_up:,.0f} robot-steps/s")
    print(f"end-to-end: {n / (t_col + t_up):,.0f} robot-steps/s (target >= 5,000)")


if __name__ == "__main__":
    main()
