"""Rollouts collected in a second process while the update trains (``TrainConfig.overlap``).

The rollout process is a :class:`~hamron.train.ppo.Trainer` of the same run that only collects:
it owns the environments, the sampling RNG and the robots' carry (observations, GRU states),
and a copy of the network. While the learner trains update u+1 on rollout u+1, the rollout
process collects rollout u+2 with the weights the learner had before that update (W_u): every
rollout is one update old when it is trained on.

PPO's clipping around the policy that collected a rollout would then pull each update back
towards the weights of the update before (measured: a quarter to two fifths of the samples
clipped, against a tenth without overlap, and slower learning; docs/training.md, Speed). So
the update uses the decoupled objective (:func:`~hamron.train.ppo.ppo_loss`, ``prox_logp``):
its ratio is clipped around the *proximal* policy, the weights the update starts from, whose
log-probabilities of the rollout's actions the rollout process computes first, minibatch by
minibatch in the update's order, while the update already runs on the first ones; then it
collects the next rollout with the same weights. ``losses/policy_lag_kl`` measures the lag: the
approximate KL between the collecting and the proximal policy over the rollout (0 up to
rounding without overlap). On 2 cores the two processes run at 1 thread each, so the update,
the slower stage, sets the pace.

The rollouts (two slots, one filled while the other is trained on) and the weights pass through
files in shared memory (``/dev/shm``) that both processes map; the learner removes them as soon
as both have. Commands and answers (plain data: the checkpoint's safe format, never pickles) go
over a socket pair. A checkpoint takes from the rollout process the state from which the next
rollout the learner has not taken starts, and the weights it is (or will be) collected with
(``behaviour_model``): a resumed run collects that rollout again with them, and goes on
bit-identical to an uninterrupted one.

The rollout process ignores SIGINT and SIGTERM (the learner takes a stop, saves with its state,
then ends it), ends when the socket closes, and is killed by the kernel if the learner dies; if it
dies, the learner fails at once with :class:`~hamron.train.workers.WorkerFailed`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterable, Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hamron.train.rollout import Buffers, Rollout, RolloutShape, minibatches, sequences
from hamron.train.workers import TIMEOUT, WorkerFailed, decode, die_with_parent, encode

START_TIMEOUT_S = 120.0  # to import torch, build the environments and load the checkpoint
SLOTS = 2  # one rollout filled while the other is trained on


def shared_memory_root(needed: int) -> str:
    """A folder for ``needed`` bytes of shared files: the RAM-backed ``/dev/shm`` where it has
    room for twice that (a container's may hold only 64 MB, and a write past a full tmpfs kills
    the process with SIGBUS), else the temp folder (disk-backed; the page cache serves it)."""
    shm = Path("/dev/shm")
    if shm.is_dir():
        st = os.statvfs(shm)
        if st.f_bavail * st.f_frsize >= 2 * needed:
            return str(shm)
    return tempfile.gettempdir()


def shared_tensor(folder: Path, name: str, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """A tensor mapped from ``folder/name`` (created, zero-filled, where it does not exist):
    writes by one process that maps it are seen by every other."""
    return torch.from_file(str(folder / name), shared=True, size=math.prod(shape), dtype=dtype).view(shape)


@dataclasses.dataclass
class SharedSlot:
    """One rollout's tensors in shared memory, and the proximal log-probabilities of its actions
    in the update's sequence layout ``[L, C * B]``."""

    buffers: Buffers
    chunk_h: torch.Tensor
    next_value: torch.Tensor
    prox: torch.Tensor

    @staticmethod
    def specs(shape: RolloutShape) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        """name -> (shape, dtype) of every tensor of a slot."""
        return shape.tensors() | {"prox": ((shape.chunk_len, shape.num_sequences), torch.float32)}

    @classmethod
    def open(cls, folder: Path, k: int, shape: RolloutShape) -> SharedSlot:
        specs = cls.specs(shape)

        def alloc(name: str, size: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
            return shared_tensor(folder, f"slot{k}_{name}", size, dtype)

        extra = {name: alloc(name, *specs[name]) for name in ("chunk_h", "next_value", "prox")}
        return cls(Buffers.allocate(shape, alloc), **extra)


class SharedMemory:
    """The weights (one flat float32 vector) and the rollout slots both processes map."""

    @staticmethod
    def size(shape: RolloutShape, n_weights: int) -> int:
        """Bytes of the shared files."""
        slot = sum(math.prod(size) * dtype.itemsize for size, dtype in SharedSlot.specs(shape).values())
        return SLOTS * slot + 4 * n_weights

    def __init__(self, folder: Path, shape: RolloutShape, n_weights: int):
        self.weights = shared_tensor(folder, "weights", (n_weights,), torch.float32)
        self.slots = [SharedSlot.open(folder, k, shape) for k in range(SLOTS)]

    def write_weights(self, params: Iterable[torch.Tensor]) -> None:
        with torch.no_grad():
            torch.cat([p.detach().reshape(-1) for p in params], out=self.weights)

    def read_weights(self, params: Iterable[torch.Tensor]) -> None:
        """Copy the shared weights into ``params`` (copies: the learner writes the shared vector
        again while the rollout that read it goes on)."""
        offset = 0
        with torch.no_grad():
            for p in params:
                p.copy_(self.weights[offset : offset + p.numel()].view_as(p))
                offset += p.numel()


def send(conn: Connection, msg: dict[str, Any]) -> None:
    conn.send_bytes(encode(msg))


class RolloutProcess:
    """The learner's end: starts the rollout process, gives it the weights to collect with,
    starts its rollouts and takes them, asks for its state (for a checkpoint), and ends it."""

    def __init__(self, setup: dict[str, Any], shape: RolloutShape, n_weights: int):
        """``setup``: the run, as :func:`hamron.train.workers.trainer_setup` gives it."""
        self.proc: subprocess.Popen | None = None
        self.conn: Connection | None = None
        self.in_flight: int | None = None  # the slot of the rollout started and not yet received
        self.ready: tuple[int, dict[str, float], float] | None = None  # received, not yet taken: slot, stats, seconds
        self.next_slot = 0
        self.taken_slot: int | None = None  # the slot of the rollout taken last
        self.prox_done = self.prox_total = 0  # minibatches of proximal log-probabilities received, asked for
        folder = Path(tempfile.mkdtemp(prefix="hamron-rollouts-", dir=shared_memory_root(SharedMemory.size(shape, n_weights))))
        try:
            self.shared = SharedMemory(folder, shape, n_weights)
            ours, theirs = socket.socketpair()
            with theirs:
                cmd = [sys.executable, "-m", "hamron.train.overlap", "--fd", str(theirs.fileno())]
                self.proc = subprocess.Popen(cmd, pass_fds=(theirs.fileno(),))
            self.conn = Connection(ours.detach())
            self._send({"op": "setup", "setup": setup, "folder": str(folder), "shape": dataclasses.asdict(shape), "n_weights": n_weights})
            self._receive("ready", START_TIMEOUT_S)
        except BaseException:
            self.close(timeout=0.0)
            raise
        finally:
            with contextlib.suppress(OSError):  # both have mapped the files (or the start failed)
                for f in folder.iterdir():
                    f.unlink()
                folder.rmdir()

    def _send(self, msg: dict[str, Any]) -> None:
        try:
            send(self.conn, msg)
        except OSError as e:
            raise WorkerFailed(f"the rollout process ended (exit code {self.proc.poll()}; its error is in the log above)") from e

    def _receive(self, op: str, timeout: float = TIMEOUT.total_seconds()) -> dict[str, Any]:
        try:
            if not self.conn.poll(timeout):
                raise WorkerFailed(f"the rollout process did not answer within {timeout:.0f} s")
            msg = decode(self.conn.recv_bytes())
        except (EOFError, OSError) as e:
            code = None if self.proc is None else self.proc.poll()
            raise WorkerFailed(f"the rollout process ended (exit code {code}; its error is in the log above)") from e
        if msg["op"] == "error":
            raise WorkerFailed(f"the rollout process failed: {msg['error']}")
        if msg["op"] != op:
            raise RuntimeError(f"the rollout process answered {msg['op']!r}, not {op!r}")
        return msg

    def set_weights(self, params: Iterable[torch.Tensor]) -> None:
        """The weights the next rollout started will be collected with (and the proximal policy's)."""
        if self.in_flight is not None or self.prox_done < self.prox_total:
            raise RuntimeError("the rollout process is working with its weights: they cannot change now")
        self.shared.write_weights(params)

    def behaviour_model(self, named_params: Iterable[tuple[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """The weights of the next rollout (under way, or to be started) as a state dict shaped
        like ``named_params`` (a network's ``named_parameters()``)."""
        copies = {name: torch.empty_like(p, device="cpu") for name, p in named_params}
        self.shared.read_weights(copies.values())
        return copies

    def start(self) -> None:
        if self.in_flight is not None or self.ready is not None:
            raise RuntimeError("a rollout is already under way or waiting to be taken")
        self._send({"op": "collect", "slot": self.next_slot})
        self.in_flight, self.next_slot = self.next_slot, (self.next_slot + 1) % SLOTS

    def start_proximal(self, order: np.ndarray, num_minibatches: int) -> ProximalLogProbs:
        """Have the rollout process compute the log-probabilities of the rollout taken last under
        the weights set now, minibatch by minibatch in ``order`` (:func:`minibatches`)."""
        if self.taken_slot is None or self.prox_done < self.prox_total:
            raise RuntimeError("no rollout taken, or its proximal log-probabilities are still under way")
        self._send({"op": "proximal", "slot": self.taken_slot, "order": np.asarray(order), "num_minibatches": num_minibatches})
        self.prox_done, self.prox_total = 0, len(minibatches(order, num_minibatches))
        return ProximalLogProbs(self, self.shared.slots[self.taken_slot].prox, order)

    def wait_proximal(self, count: int | None = None) -> None:
        """Until the first ``count`` minibatches (None: all) of the proximal log-probabilities are in."""
        count = self.prox_total if count is None else min(count, self.prox_total)
        while self.prox_done < count:
            self._receive("proximal")
            self.prox_done += 1

    def settle(self) -> None:
        """Wait until the proximal log-probabilities and the rollout under way, if any, are
        computed; the rollout stays to be taken."""
        self.wait_proximal()
        if self.in_flight is not None:
            msg = self._receive("collected")
            self.ready, self.in_flight = (self.in_flight, msg["stats"], msg["seconds"]), None

    def take(self) -> tuple[Rollout, float]:
        """The next rollout (started now if none is under way) and the seconds it took to
        collect. Its tensors are the shared slot's: valid until the rollout after the next is
        started."""
        if self.in_flight is None and self.ready is None:
            self.start()
        self.settle()
        k, stats, seconds = self.ready
        self.ready, self.taken_slot = None, k
        s = self.shared.slots[k]
        return Rollout(buffers=s.buffers, chunk_h=s.chunk_h, next_value=s.next_value, stats=stats), seconds

    def state(self) -> dict[str, Any]:
        """:meth:`~hamron.train.ppo.Trainer.rollout_state` as of the start of the next rollout
        not yet taken: the state before the one collected and waiting, or else the current one."""
        self.settle()
        self._send({"op": "state", "before_last": self.ready is not None})
        return self._receive("state")["state"]

    def close(self, timeout: float = 30.0) -> None:
        """End the rollout process (it finishes a rollout under way first)."""
        if self.conn is not None:
            with contextlib.suppress(OSError):
                send(self.conn, {"op": "stop"})
            self.conn.close()
            self.conn = None
        if self.proc is not None:
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self.proc = None


@dataclasses.dataclass
class ProximalLogProbs:
    """:class:`~hamron.train.rollout.Proximal` as the rollout process computes it."""

    process: RolloutProcess
    tensor: torch.Tensor  # the slot's [L, C * B]
    order: np.ndarray

    def log_probs(self, minibatches_done: int | None = None) -> torch.Tensor:
        self.process.wait_proximal(minibatches_done)
        return self.tensor


def proximal_log_probs(
    net: torch.nn.Module, buffers: Buffers, chunk_h: torch.Tensor, out: torch.Tensor, chunk_len: int, order: np.ndarray, num_minibatches: int, log_probs
) -> Iterator[int]:
    """Write the log-probabilities of a rollout's actions (``buffers``, ``chunk_h``) under ``net``
    into ``out [L, C * B]``, minibatch by minibatch in ``order``, yielding each minibatch's index
    once it is written (the rollout process tells the learner then)."""
    data = {name: sequences(getattr(buffers, name), chunk_len) for name in ("lidar", "state", "nodes", "mask", "starts", "noise", "actions")}
    h0 = chunk_h.reshape(-1, chunk_h.shape[-1])
    for k, part in enumerate(minibatches(order, num_minibatches)):
        idx = torch.as_tensor(part)
        out[:, idx] = log_probs(net, {key: v[:, idx] for key, v in data.items()}, h0[idx])
        yield k


def serve(conn: Connection) -> None:
    """The rollout process's loop: set up, then answer the learner's commands until it stops."""
    from hamron.train.ppo import make_log_probs, read_training_state
    from hamron.train.workers import trainer_from_setup

    msg = decode(conn.recv_bytes())
    setup = msg["setup"]
    trainer = trainer_from_setup(setup, overlap=False)
    if setup["resume"]:
        trainer.restore(read_training_state(trainer.run_dir))
    shape = RolloutShape(**msg["shape"])
    if shape != trainer.rollout_shape:
        raise RuntimeError(f"the rollout's shape differs between the processes: {trainer.rollout_shape} here, {shape} in the learner")
    shared = SharedMemory(Path(msg["folder"]), shape, msg["n_weights"])
    log_probs = make_log_probs(trainer.cfg, trainer.device)
    send(conn, {"op": "ready"})
    before: dict[str, Any] | None = None  # the state the last rollout started from
    while True:
        try:
            msg = decode(conn.recv_bytes())
        except EOFError:  # the learner is gone
            return
        if msg["op"] == "collect":
            shared.read_weights(trainer.net.parameters())
            before = trainer.rollout_state()
            t0 = time.perf_counter()
            slot = shared.slots[msg["slot"]]
            rollout = trainer.collect(out=slot.buffers)
            slot.chunk_h.copy_(rollout.chunk_h)
            slot.next_value.copy_(rollout.next_value)
            send(conn, {"op": "collected", "stats": rollout.stats, "seconds": time.perf_counter() - t0})
        elif msg["op"] == "proximal":
            shared.read_weights(trainer.net.parameters())
            slot = shared.slots[msg["slot"]]
            for k in proximal_log_probs(
                trainer.net, slot.buffers, slot.chunk_h, slot.prox, trainer.cfg.chunk_len, msg["order"], msg["num_minibatches"], log_probs
            ):
                send(conn, {"op": "proximal", "k": k})
        elif msg["op"] == "state":
            send(conn, {"op": "state", "state": before if msg["before_last"] else trainer.rollout_state()})
        elif msg["op"] == "stop":
            return
        else:
            raise RuntimeError(f"unknown command {msg['op']!r}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="The rollout process of an overlapped training run (started by hamron train; not for direct use).")
    p.add_argument("--fd", type=int, required=True)
    args = p.parse_args(argv)
    die_with_parent()
    for s in (signal.SIGINT, signal.SIGTERM):  # the learner stops this process, after its checkpoint
        signal.signal(s, signal.SIG_IGN)
    conn = Connection(args.fd)
    try:
        serve(conn)
    except Exception as e:
        traceback.print_exc()
        with contextlib.suppress(OSError):
            send(conn, {"op": "error", "error": f"{type(e).__name__}: {e}"})
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
