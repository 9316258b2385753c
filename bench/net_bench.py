"""Timing of the HAMRON network on the CPU: rollout inference and one PPO minibatch pass.

Key numbers for the training loop (their readings: ``docs/training.md``, "Speed"):

- ``forward``: one inference step for B agents (no grad, deterministic mask), as in a rollout;
- ``seq+backward``: ``forward_sequence`` over T-step chunks (T*B samples) plus a backward pass
  through a PPO-like loss, as in one minibatch of the update.

Each is timed in float32 and under ``torch.autocast("cpu", dtype=torch.bfloat16)``, with 1 and
2 torch threads. Run: ``python bench/net_bench.py [--nodes 13] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import torch

from hamron.policy.hamron_net import HamronNet, HamronNetConfig
from hamron.sim.observation import STATE_DIM, S


def make_inputs(lead: tuple[int, ...], n_nodes: int, cfg: HamronNetConfig, g: torch.Generator):
    lidar = torch.rand(*lead, cfg.num_rays, generator=g) * cfg.lidar_max_range
    state = torch.randn(*lead, STATE_DIM, generator=g)
    state[..., S["pref_speed"]] = 1.0
    nodes = torch.randn(*lead, n_nodes, cfg.node_dim, generator=g)
    mask = torch.rand(*lead, n_nodes, generator=g) < 0.7
    mask[..., 0] = True
    return lidar, state, nodes, mask


def timeit(fn, repeats: int) -> tuple[float, float]:
    """Best wall time and best process CPU time (s) over ``repeats`` calls. On a shared machine
    the CPU time is the steadier figure: it leaves out the time other jobs held our cores."""
    fn()  # warm-up (allocations, oneDNN primitive creation)
    wall = cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=18, help="graph nodes N (paper_default: 3 robots + 15 humans)")
    ap.add_argument("--batch", type=int, default=768, help="agents B for inference")
    ap.add_argument("--seq-len", type=int, default=16, help="chunk length T of forward_sequence")
    ap.add_argument("--samples", type=int, default=12288, help="T*B samples per update pass")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (best is reported)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=JSON",
        help="override HamronNetConfig fields, e.g. node_embed=32 'lidar_channels=[8,16,32,32]'",
    )
    args = ap.parse_args()

    cfg = HamronNetConfig(**{k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)})
    net = HamronNet(cfg)
    print(f"HamronNet: {net.num_parameters():,} parameters; N = {args.nodes} nodes")
    print(cfg.model_dump_json())
    g = torch.Generator().manual_seed(0)
    inf_in = make_inputs((args.batch,), args.nodes, cfg, g)
    h = net.initial_state(args.batch)
    T, Bs = args.seq_len, args.samples // args.seq_len
    seq_in = make_inputs((T, Bs), args.nodes, cfg, g)
    starts = torch.rand(T, Bs, generator=g) < 0.01
    h0 = torch.randn(Bs, cfg.gru_hidden, generator=g) * 0.1
    actions = torch.randn(T, Bs, 2, generator=g)

    def infer():
        net.eval()
        with torch.no_grad():
            net(*inf_in, h, deterministic_mask=True)

    def update():
        net.train()
        net.zero_grad(set_to_none=True)
        out = net.forward_sequence(*seq_in, h0, starts, deterministic_mask=False)
        logp = out.dist().log_prob(actions).sum(-1)
        loss = -(logp.mean()) + 0.5 * out.value.square().mean() + 0.01 * out.keep_prob.mean()
        loss.backward()

    print(f"forward: B={args.batch}; seq+backward: T={T} x B={Bs}; wall / CPU time, ms")
    print(f"{'threads':>7} {'dtype':>6} {'forward':>16} {'seq+backward':>18} {'update samples/s wall / CPU':>28}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for name in args.dtypes:
            ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if name == "bf16" else contextlib.nullcontext

            def run(fn, ctx=ctx):
                def wrapped():
                    with ctx():
                        fn()

                return wrapped

            (wi, ci), (wu, cu) = timeit(run(infer), args.repeats), timeit(run(update), args.repeats)
            print(
                f"{threads:>7} {name:>6} {wi * 1e3:>7.1f} / {ci * 1e3:>6.1f} "
                f"{wu * 1e3:>8.0f} / {cu * 1e3:>7.0f} {args.samples / wu:>18,.0f} / {args.samples / cu:>7,.0f}"
            )


if __name__ == "__main__":
    main()
