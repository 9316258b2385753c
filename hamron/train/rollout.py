"""One rollout's tensors: what :meth:`~hamron.train.ppo.Trainer.collect` gathers and
:meth:`~hamron.train.ppo.Trainer.learn` trains on, in the trainer's own memory or in memory
shared with the rollout process of :mod:`hamron.train.overlap`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch

# (name, shape, dtype) -> a tensor of that shape: where a rollout's tensors live
Allocator = Callable[[str, tuple[int, ...], torch.dtype], torch.Tensor]


def zeros_on(device: torch.device | str) -> Allocator:
    return lambda name, shape, dtype: torch.zeros(shape, dtype=dtype, device=device)


@dataclass(frozen=True)
class RolloutShape:
    """The sizes of one rollout: ``steps`` T per environment, ``agents`` B = E x R, LiDAR
    ``rays``, ``nodes`` N (a mixture's largest) of ``node_features`` F, the robot-state width,
    the GRU's ``hidden`` size, and ``chunk_len`` L (the update's sequences; L divides T)."""

    steps: int
    agents: int
    rays: int
    nodes: int
    node_features: int
    state_dim: int
    hidden: int
    chunk_len: int

    @property
    def num_sequences(self) -> int:
        """The update's GRU sequences: C = T / L chunks of every agent."""
        return self.steps // self.chunk_len * self.agents

    def tensors(self) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        """Every tensor of a :class:`Rollout`: the :class:`Buffers` fields, ``chunk_h`` and
        ``next_value``; name -> (shape, dtype)."""
        T, B, N, f32 = self.steps, self.agents, self.nodes, torch.float32
        return {
            "lidar": ((T, B, self.rays), f32), "state": ((T, B, self.state_dim), f32),
            "nodes": ((T, B, N, self.node_features), f32), "mask": ((T, B, N), torch.bool),
            "valid": ((T, B), f32), "starts": ((T, B), torch.bool), "noise": ((T, B, N, 2), f32),
            "actions": ((T, B, 2), f32), "logprobs": ((T, B), f32), "values": ((T, B), f32),
            "rewards": ((T, B), f32), "dones": ((T, B), f32),
            "chunk_h": ((T // self.chunk_len, B, self.hidden), f32), "next_value": ((B,), f32),
        }  # fmt: skip


@dataclass
class Buffers:
    """Per-step buffers of one rollout, ``[T, B, ...]``."""

    lidar: torch.Tensor
    state: torch.Tensor
    nodes: torch.Tensor
    mask: torch.Tensor
    valid: torch.Tensor  # the agent was in the world (loss weight)
    starts: torch.Tensor  # the agent was reset just before step t
    noise: torch.Tensor  # Gumbel noise of the interaction filter
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor

    @classmethod
    def allocate(cls, shape: RolloutShape, alloc: Allocator) -> Buffers:
        specs = shape.tensors()
        return cls(**{name: alloc(name, *specs[name]) for name in cls.__dataclass_fields__})


class Proximal(Protocol):
    """The log-probabilities of a rollout's actions under the weights the update starts from,
    computed elsewhere while the update runs (:mod:`hamron.train.overlap`), minibatch by
    minibatch in the first epoch's order."""

    order: Sequence[int]  # the first epoch's permutation of the sequences

    def log_probs(self, minibatches_done: int | None = None) -> torch.Tensor:
        """``[L, C * B]`` in the sequences' layout, once the first ``minibatches_done``
        minibatches of ``order`` (None: all) are in (waits for them)."""
        ...


@dataclass
class Rollout:
    """What :meth:`Trainer.collect` gathered and :meth:`Trainer.learn` trains on."""

    buffers: Buffers
    chunk_h: torch.Tensor  # [T / L, B, H] GRU state at the start of each chunk of L steps
    next_value: torch.Tensor  # [B] V(observation after the last step), the GAE bootstrap
    stats: dict[str, float]  # reward terms and episode metrics of the rollout (recording names)
    proximal: Proximal | None = None  # with overlap: the proximal policy of the update (ppo_loss)


def sequences(x: torch.Tensor, chunk_len: int) -> torch.Tensor:
    """A rollout tensor ``[T, B, ...]`` as the update's GRU sequences ``[L, C * B, ...]`` (``C =
    T / L`` chunks of ``L = chunk_len`` steps): chunk c of agent b is sequence ``c * B + b``."""
    T, B = x.shape[:2]
    C = T // chunk_len
    return x.reshape(C, chunk_len, B, *x.shape[2:]).transpose(0, 1).reshape(chunk_len, C * B, *x.shape[2:])


def minibatches(order: Sequence[int], num_minibatches: int) -> list[Sequence[int]]:
    """The update's minibatches of one epoch: ``order`` (a permutation of the sequences) in
    consecutive pieces of ``len(order) // num_minibatches`` (at least 1; a smaller last piece
    where it does not divide)."""
    size = max(1, len(order) // num_minibatches)
    return [order[start : start + size] for start in range(0, len(order), size)]
