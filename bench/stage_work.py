"""The core time of each stage of one training update, and the end-to-end rate the machine's
cores could reach at best with the stages shared out perfectly among them.

One trainer (the default ``TrainConfig`` with ``--compile``, at ``--threads``) runs, update by
update, its three stages one after the other and times each:

- ``collect``: one rollout (simulate + infer);
- ``proximal``: the log-probabilities of that rollout's actions under the weights the update
  starts from, minibatch by minibatch (what ``--overlap``'s rollout process computes for the
  decoupled objective, :func:`hamron.train.overlap.proximal_log_probs`);
- ``learn``: the PPO update.

Their sum is the core time one update needs (at 1 thread, core-seconds). However the stages are
arranged over the machine's cores (a second process, data-parallel workers), an update cannot
take less than that sum divided by the cores, so ``cores x robot-steps / sum`` bounds the
end-to-end robot-steps/s of this network and objective on this machine: with the proximal pass
(``--overlap``) and without it (one process). A second thread per stage adds less than a
second core does here, so 1 thread gives the bound. Run::

    python bench/stage_work.py [--updates 8] [--threads 1] [--compile both] [--cores 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np
import torch

from hamron.train.config import TrainConfig
from hamron.train.overlap import SharedSlot, proximal_log_probs
from hamron.train.ppo import Trainer, make_log_probs, use_threads


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=8, help="timed updates, after two untimed ones (compilation)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compile", default="both", help="TrainConfig.compile")
    p.add_argument("--cores", type=int, default=os.cpu_count(), help="cores to share the stages out among (default: this machine's)")
    args = p.parse_args()
    use_threads(args.threads)
    cfg = TrainConfig(robots=3, total_steps=10**9, threads=args.threads, compile=args.compile)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"collect": [], "proximal": [], "learn": []}
    with tempfile.TemporaryDirectory() as tmp, Trainer(cfg, tmp) as tr:
        log_probs = make_log_probs(cfg, tr.device)
        prox_shape, prox_dtype = SharedSlot.specs(tr.rollout_shape)["prox"]  # as the rollout process holds them
        prox = torch.empty(prox_shape, dtype=prox_dtype)
        for i in range(2 + args.updates):
            t0 = time.perf_counter()
            rollout = tr.collect()
            t1 = time.perf_counter()
            order = rng.permutation(tr.rollout_shape.num_sequences)
            for _ in proximal_log_probs(tr.net, rollout.buffers, rollout.chunk_h, prox, cfg.chunk_len, order, cfg.num_minibatches, log_probs):
                pass
            t2 = time.perf_counter()
            tr.learn(rollout)
            t3 = time.perf_counter()
            if i >= 2:
                for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                    times[name].append(dt)
        steps = tr.batch_steps
    print(f"paper_default, 3 robots, {steps:,} robot-steps an update; threads {args.threads}, torch.compile: {args.compile}; load {os.getloadavg()[0]:.2f}")
    med = {name: statistics.median(v) for name, v in times.items()}
    for name, v in times.items():
        print(f"  {name}: median {med[name] * 1e3:.0f} ms (min {min(v) * 1e3:.0f}, max {max(v) * 1e3:.0f}) an update")
    with_prox = sum(med.values())
    without = with_prox - med["proximal"]
    print(f"core time an update: {with_prox * 1e3:.0f} ms with the proximal pass, {without * 1e3:.0f} ms without")
    print(f"bound on {args.cores} cores, with the proximal pass (--overlap): {args.cores * steps / with_prox:,.0f} robot-steps/s")
    print(f"bound on {args.cores} cores, without it: {args.cores * steps / without:,.0f} robot-steps/s")


if __name__ == "__main__":
    main()
