"""Two levers of the training update, each timed in one process against what it replaced:

- ``relu``: the compiled update with ReLU's own backward (a boolean mask per activation) against
  :class:`~hamron.policy.layers.ReLUGradFromOutput` (the gradient times ``sign(output)``, the
  default): inductor's CPU kernels load and store boolean tensors slowly on AVX2;
- ``adam``: Adam's for-loop implementation against the fused one (the default).

Two trainers of the same configuration take turns update by update (so the host's drift from
hour to hour hits both alike); each prints its rollout, update and end-to-end robot-steps/s,
then the update's ratio new / old. Run::

    python bench/update_levers.py relu [--threads 2] [--updates 8] [--compile both]
    python bench/update_levers.py adam --compile none --threads 1
"""

from __future__ import annotations

import argparse
import os
import tempfile

import torch
import torch.nn.functional as F

import hamron.policy.layers as layers
from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer, use_threads


class MaskedReLU:
    """Stands in for ReLUGradFromOutput while the old trainer's graphs are traced and run:
    ``F.relu``, whose backward keeps a boolean mask."""

    @staticmethod
    def apply(x: torch.Tensor) -> torch.Tensor:
        return F.relu(x)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lever", choices=("relu", "adam"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--updates", type=int, default=8)
    p.add_argument("--compile", default="both", help="TrainConfig.compile (the relu lever acts only in compiled graphs)")
    p.add_argument("--precision", default="auto")
    args = p.parse_args()
    cfg = TrainConfig(robots=3, total_steps=10**9, threads=args.threads, compile=args.compile, precision=args.precision)
    new_relu = layers.ReLUGradFromOutput
    # (label, ReLU autograd function while it runs, fused Adam)
    if args.lever == "relu":
        variants = [("ReLU's own backward (old)", MaskedReLU, True), ("sign(output) backward (new)", new_relu, True)]
    else:
        variants = [("for-loop Adam (old)", new_relu, False), ("fused Adam (new)", new_relu, True)]
    # Dynamo guards on the module global the ReLU reads, so each trainer keeps its own graphs.
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 16)
    trainers = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, fn, fused) in enumerate(variants):
            layers.ReLUGradFromOutput = fn
            tr = Trainer(cfg, os.path.join(tmp, str(i)))
            tr.opt = torch.optim.Adam(tr.net.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=fused)
            tr.run_update()  # warm-up: compilation, allocator
            tr.time_rollout = tr.time_update = 0.0
            trainers.append((label, fn, tr))
        for _ in range(args.updates):
            for _, fn, tr in trainers:
                layers.ReLUGradFromOutput = fn
                use_threads(cfg.threads)
                tr.run_update()
    layers.ReLUGradFromOutput = new_relu
    print(f"paper_default, {args.lever}; {trainers[0][2].precision}, threads {cfg.threads}, compile {cfg.compile}; load {os.getloadavg()[0]:.2f}")
    rates = []
    for label, _, tr in trainers:
        n = args.updates * tr.batch_steps
        rates.append(n / tr.time_update)
        print(f"{label}: rollout {n / tr.time_rollout:,.0f}  update {n / tr.time_update:,.0f}  end to end {n / (tr.time_rollout + tr.time_update):,.0f} robot-steps/s")
    print(f"update ratio new / old: {rates[1] / rates[0]:.2f}x")


if __name__ == "__main__":
    main()
