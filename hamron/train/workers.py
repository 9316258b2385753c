"""Data-parallel training in worker processes on one machine (``TrainConfig.workers``).

Each of the W processes owns ``num_envs / W`` environments and a copy of the network; every
minibatch's gradients are averaged over the processes before the (identical) optimiser step, so
the copies stay equal. On a 2-core machine two 1-thread processes train faster than one
2-thread process: torch's small ops scale badly over threads, and the simulator's kernels run
on both cores at once (docs/training.md, "Speed").

Rank 0 is the ``hamron train`` process: it starts ranks 1..W-1 as ``python -m
hamron.train.workers`` children in its own process group (so a stop of the group reaches them),
writes the run folder (checkpoint, progress, recording) and is the only one that does. The
processes talk through a ``torch.distributed`` Gloo group on 127.0.0.1 and its key-value store:
gradients by all-reduce; the decisions to stop or to save, taken together at the end of each
update, by all-reduce too (a signal may reach one process only); rollout statistics and, at each
checkpoint, the workers' environment and RNG states through the store, serialised as the
checkpoint's safe plain data (never pickles). A worker whose parent dies is killed by the kernel
(``PR_SET_PDEATHSIG``); a process that fails breaks the group, and the others fail with it
instead of waiting.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import datetime
import io
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from hamron.policy.checkpoint import from_safe, to_safe
from hamron.ports import LOOPBACK
from hamron.sim.config import SEED_MAX

# Long enough for a cold torch.compile of the update (about 90 s) or a recorded evaluation
# episode on rank 0 while the others wait; a dead peer is noticed at once (its socket closes).
TIMEOUT = datetime.timedelta(seconds=600)
START_TIMEOUT = datetime.timedelta(seconds=120)  # for the workers to import torch and connect

# Rollout statistics that are means over the episodes that ended: merged weighted by episodes.
EPISODE_MEANS = frozenset({
    "charts/success_rate", "charts/collision_rate", "charts/timeout_rate", "charts/intrusion_ratio", "charts/intrusion_ratio_pred",
    "charts/collision_human_rate", "charts/collision_robot_rate", "charts/collision_obstacle_rate",
    "charts/collision_wall_rate", "charts/episodic_return",
})  # fmt: skip
EPISODES = "charts/episodes"


def worker_seed(seed: int, rank: int) -> int:
    """The seed of rank ``rank``'s environments and sampling: rank 0 keeps the run's seed (one
    worker trains exactly as before); the others draw theirs from it."""
    if rank == 0:
        return seed
    return int(np.random.SeedSequence([seed, rank]).generate_state(1)[0] % SEED_MAX)


def encode(obj: Any) -> bytes:
    """Plain data (tensors, numpy arrays, numbers, strings, containers) as checkpoint bytes."""
    buf = io.BytesIO()
    torch.save(to_safe(obj, "worker message"), buf)
    return buf.getvalue()


def decode(raw: bytes) -> Any:
    return from_safe(torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True))


def merge_stats(per_rank: list[dict[str, float]]) -> dict[str, float]:
    """One update's statistics over the ranks: episode means weighted by each rank's episodes,
    the episode count summed, everything else (per-step reward terms, losses) averaged."""
    out: dict[str, float] = {}
    keys = {k for s in per_rank for k in s}
    for k in keys:
        have = [s for s in per_rank if k in s]
        if k == EPISODES:
            out[k] = float(sum(s[k] for s in have))
        elif k in EPISODE_MEANS:
            w = [s.get(EPISODES, 0.0) for s in have]
            total = sum(w)
            out[k] = sum(wi * s[k] for wi, s in zip(w, have, strict=True)) / total if total > 0 else float(sum(s[k] for s in have) / len(have))
        else:
            out[k] = float(sum(s[k] for s in have) / len(have))
    return out


class WorkerFailed(RuntimeError):
    """Another process of the run failed or was killed: this one cannot go on."""


def wait(work) -> None:
    try:
        work.wait()
    except RuntimeError as e:  # Gloo's error when a peer's connection closes
        raise WorkerFailed(f"another process of this data-parallel run ended ({str(e).splitlines()[0]})") from e


class Collective:
    """One process's end of the group: rank, world size, and the operations the trainer needs."""

    def __init__(self, store: dist.Store, rank: int, world: int):
        self.store, self.rank, self.world = store, rank, world
        self.group = dist.ProcessGroupGloo(store, rank, world, TIMEOUT)
        self._grads: torch.Tensor | None = None
        self._round = 0  # keys of the store are per round, so that no value is read twice

    # ---- every minibatch
    def average_gradients(self, params: Iterable[torch.Tensor]) -> None:
        """Replace every parameter's gradient by its mean over the ranks (one all-reduce)."""
        grads = [p.grad for p in params if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        host = flat.cpu()  # Gloo reduces in host memory (a copy only for a GPU's gradients)
        wait(self.group.allreduce([host]))
        flat.copy_(host).div_(self.world)
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()

    # ---- every update
    def agree(self, *flags: bool) -> tuple[bool, ...]:
        """Each flag: whether any rank raised it."""
        t = torch.tensor([float(f) for f in flags])
        wait(self.group.allreduce([t], dist.ReduceOp.MAX))
        return tuple(bool(x) for x in t.tolist())

    def gather(self, name: str, value: Any) -> list[Any] | None:
        """Rank 0: the values of every rank (its own first); other ranks: None."""
        self._round += 1
        key = f"{name}/{self._round}"
        if self.rank != 0:
            self.store.set(f"{key}/{self.rank}", encode(value))
            return None
        out = [value]
        for r in range(1, self.world):
            out.append(decode(self.store.get(f"{key}/{r}")))
            self.store.delete_key(f"{key}/{r}")
        return out


def weights_digest(params: Iterable[torch.Tensor]) -> list[float]:
    """A cheap fingerprint of the weights (per-tensor sums), to check that the ranks agree."""
    with torch.no_grad():
        return [float(p.double().sum()) for p in params]


class WorkerGroup:
    """Rank 0's side: starts the worker processes, connects to them, and ends them."""

    def __init__(self, cfg, run_dir: Path, scenario, net_config, resume: bool, mix_scenarios=None):
        """``scenario``: the run's; ``mix_scenarios``: a mixture run's components (name ->
        scenario), each worker building its own share of them (``num_envs / workers``)."""
        world = cfg.workers
        self.store = dist.TCPStore(LOOPBACK, 0, world, True, timeout=START_TIMEOUT, wait_for_workers=False)
        self.store.set("setup", json.dumps(trainer_setup(cfg, run_dir, scenario, net_config, resume, mix_scenarios)))
        cmd = [sys.executable, "-m", "hamron.train.workers", "--port", str(self.store.port), "--world", str(world)]
        self.procs = [subprocess.Popen([*cmd, "--rank", str(r)]) for r in range(1, world)]
        try:
            self._wait_ready(START_TIMEOUT.total_seconds())
            self.collective = Collective(self.store, 0, world)  # returns once every worker has joined
        except BaseException:
            self.close(timeout=0.0)
            raise

    def _wait_ready(self, timeout: float) -> None:
        """Until every worker has set up its trainer; RuntimeError at once if one exits first."""
        deadline = time.monotonic() + timeout
        for r, p in enumerate(self.procs, start=1):
            while not self.store.check([f"ready/{r}"]):
                if p.poll() is not None:
                    raise RuntimeError(f"training worker {r} exited with code {p.returncode} before it joined (its error is in the log above)")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"training worker {r} did not join within {timeout:.0f} s")
                time.sleep(0.05)

    def close(self, timeout: float = 30.0) -> None:
        """Wait for the workers to end (they end with the budget or an agreed stop); stop any
        that does not."""
        for p in self.procs:
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(10)
                if p.poll() is None:
                    p.kill()


def trainer_setup(cfg, run_dir: Path, scenario, net_config, resume: bool, mix_scenarios=None) -> dict[str, Any]:
    """What another process needs to build this run's trainer (:func:`trainer_from_setup`), as
    JSON-able data: the settings, the scenario (or a mixture's components), the network config,
    the run folder and whether it resumes."""
    return {
        "train_config": cfg.model_dump(mode="json"), "scenario": scenario.model_dump(mode="json"),
        "net_config": net_config.model_dump(mode="json"), "run_dir": str(run_dir), "resume": resume,
        "scenario_mix": None if mix_scenarios is None else {k: sc.model_dump(mode="json") for k, sc in mix_scenarios.items()},
    }  # fmt: skip


def trainer_from_setup(setup: dict[str, Any], rank: int = 0, **changes: Any):
    """The trainer :func:`trainer_setup` describes (``changes``: settings that differ in this
    process), not yet restored from the run's checkpoint."""
    from hamron.policy.networks import parse_network_config
    from hamron.sim.scenario import Scenario
    from hamron.train.config import TrainConfig
    from hamron.train.ppo import Trainer

    cfg = TrainConfig.model_validate(setup["train_config"] | changes)
    if setup.get("scenario_mix") is not None:
        scenarios = {"mix_scenarios": {k: Scenario.model_validate(v) for k, v in setup["scenario_mix"].items()}}
    else:
        scenarios = {"scenario": Scenario.model_validate(setup["scenario"])}
    return Trainer(cfg, Path(setup["run_dir"]), net_config=parse_network_config(cfg.arch, setup["net_config"]), rank=rank, **scenarios)


def die_with_parent() -> None:
    """Linux: have the kernel kill this process when its parent (rank 0) dies."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="A data-parallel training worker (started by hamron train; not for direct use).")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--world", type=int, required=True)
    p.add_argument("--rank", type=int, required=True)
    args = p.parse_args(argv)
    die_with_parent()
    from hamron.train.ppo import read_training_state

    store = dist.TCPStore(LOOPBACK, args.port, args.world, False, timeout=START_TIMEOUT)
    setup = json.loads(store.get("setup"))
    trainer = trainer_from_setup(setup, rank=args.rank)
    if setup["resume"]:
        trainer.restore(read_training_state(trainer.run_dir))
    store.set(f"ready/{args.rank}", "1")
    trainer.collective = Collective(store, args.rank, args.world)
    trainer.train(progress=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
