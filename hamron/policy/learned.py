"""The :class:`Policy` around a trained network of any architecture (:mod:`hamron.policy.networks`):
numpy in, numpy out, one recurrent state per agent slot."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from hamron.policy.base import Policy
from hamron.policy.hamron_net import sample_gumbel
from hamron.sim.config import SimConfig
from hamron.sim.observation import Observation, S


class LearnedPolicy(Policy):
    """Acts with a policy network. Deterministic by default (actor mean; HAMRON's argmax keep
    mask); ``deterministic=False`` samples HAMRON's Gumbel mask and the Gaussian from its own
    seeded generator.

    After each :meth:`act`, ``last_value`` (``[B]``) holds the critic's value and, for a network
    that attends over the detected nodes, ``last_attention`` and ``last_keep`` (``[B, N]``
    float32) what it attended to, for the sandbox; they stay None for one that does not.
    """

    def __init__(
        self,
        sim: SimConfig,
        net: nn.Module,
        *,
        deterministic: bool = True,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        name: str | None = None,
    ):
        super().__init__(sim)
        from hamron.policy.networks import architecture_of

        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        self.name = name or architecture_of(net.cfg)
        self.deterministic = deterministic
        self.generator = torch.Generator(device="cpu")
        if seed is not None:
            self.generator.manual_seed(seed)
        self.hidden: Tensor | None = None  # [B, H]
        self.last_attention: np.ndarray | None = None
        self.last_keep: np.ndarray | None = None
        self.last_value: np.ndarray | None = None

    def reset(self, done: np.ndarray | None = None) -> None:
        if done is None or self.hidden is None:
            self.hidden = None
            return
        done_t = torch.as_tensor(np.asarray(done, dtype=bool).reshape(-1), device=self.device)
        self.hidden[done_t] = 0.0

    @torch.no_grad()
    def act(self, obs: Observation) -> np.ndarray:
        B = obs.active.shape[0]
        if self.hidden is None or self.hidden.shape[0] != B:
            self.hidden = self.net.initial_state(B, self.device)
        t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=self.device)  # noqa: E731
        lidar, state, nodes = t(obs.lidar), t(obs.state), t(obs.nodes)
        mask = t(obs.mask, torch.bool)
        noise = None
        if not self.deterministic:
            noise = sample_gumbel((*mask.shape, 2), self.generator).to(self.device)
        out = self.net(
            lidar, state, nodes, mask, self.hidden, deterministic_mask=self.deterministic, gumbel_noise=noise
        )
        active = t(obs.active, torch.bool)
        self.hidden = torch.where(active.unsqueeze(-1), out.h_new, 0.0)
        action = out.mean
        if not self.deterministic:
            eps = torch.randn(action.shape, generator=self.generator).to(self.device)
            action = action + out.log_std.exp() * eps
        action = action.double().cpu().numpy()
        # Clip to the robot's preferred speed (norm), zero for robots out of the world.
        v_max = obs.state[:, S["pref_speed"]].astype(np.float64)
        norm = np.linalg.norm(action, axis=-1)
        # (1 - 1e-12): rounding in the rescale must not leave the norm a hair above v_max.
        scale = np.where(norm > v_max, v_max / np.maximum(norm, 1e-12) * (1.0 - 1e-12), 1.0)
        action *= (scale * obs.active)[:, None]
        as_array = lambda x: None if x is None else x.float().cpu().numpy()  # noqa: E731
        self.last_attention, self.last_keep = as_array(out.attention), as_array(out.keep)
        self.last_value = as_array(out.value)
        return action
