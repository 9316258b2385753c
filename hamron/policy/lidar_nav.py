"""The LiDAR-Nav baseline after Fan et al. [4] (paper Table I): a policy that sees nothing but its
LiDAR and its own goal and velocity.

Per agent::

    last 3 LiDAR scans [B, 3, n_rays] --conv 32 k5 s2--conv 32 k3 s2--> 256 units --+
    goal (robot frame) [B, 2], velocity (robot frame) [B, 2] ------------------------+--> 128 units --> actor, critic

Choices, and why:

- **The scan history is the recurrent state.** The network keeps the previous two scans as its
  state ``h [B, 2 * n_rays + 1]`` (the last entry: 1 once it holds a scan), so the trainer's
  rollout, its chunked update and the sandbox carry it exactly as they carry HAMRON's GRU
  state, and a reset zeroes it. At an episode's first step (state 0) the current scan stands in
  for the missing older ones, as Fan et al.'s stack starts from copies of the first scan.
- **Shared trunk.** Actor and critic share the layers up to the 128 units (Fan et al. train a
  separate value network of the same shape); one trunk costs half the update.
- **Our frames and units.** Our robots are holonomic: the velocity is (vx, vy) in the robot
  frame, not Fan et al.'s (v, w); the goal is (x, y) in the robot frame. Lengths are divided by
  ``distance_scale``, speeds by ``speed_scale``, ranges by the LiDAR's range, as HAMRON's inputs.
- **Action mean** as HAMRON's: ``pref_speed * tanh(raw)``, a Gaussian with a learned log-std.
"""

from __future__ import annotations

import torch
from pydantic import Field
from torch import Tensor, nn

from hamron.policy.layers import LidarEncoder, NetConfig, NetOutput, layer, relu, squashed_mean
from hamron.sim.observation import S

SCANS = 3  # scans stacked: the current one and the two before
GOAL_VEL = [S["goal_x"], S["goal_y"], S["vel_x"], S["vel_y"]]


class LidarNavConfig(NetConfig):
    """Sizes and input scales of :class:`LidarNavNet` (Fan et al.'s layer sizes)."""

    conv_channels: tuple[int, int] = Field((32, 32), description="Filters of the two 1D convs.")
    conv_kernels: tuple[int, int] = Field((5, 3), description="Kernel sizes of the two convs.")
    conv_strides: tuple[int, int] = Field((2, 2), description="Strides of the two convs.")
    scan_features: int = Field(256, ge=1, description="Width of the layer after the convs.")
    hidden: int = Field(128, ge=1, description="Width of the layer that joins the scans with the goal and velocity.")


class LidarNavNet(nn.Module):
    """LiDAR-Nav actor-critic; the interface of :class:`~hamron.policy.hamron_net.HamronNet`
    (``nodes``, ``mask`` and ``gumbel_noise`` are accepted and ignored)."""

    def __init__(self, cfg: LidarNavConfig | None = None):
        super().__init__()
        cfg = cfg or LidarNavConfig()
        self.cfg = cfg
        self.scans = LidarEncoder(
            cfg.num_rays, cfg.lidar_max_range, cfg.conv_channels, cfg.conv_kernels, cfg.conv_strides,
            cfg.scan_features, in_channels=SCANS,
        )  # fmt: skip
        self.joint = layer(cfg.scan_features + len(GOAL_VEL), cfg.hidden)
        self.actor = layer(cfg.hidden, 2, gain=0.01)
        self.critic = layer(cfg.hidden, 1, gain=1.0)
        self.log_std = nn.Parameter(torch.full((2,), cfg.log_std_init))
        scale = [1.0 / cfg.distance_scale] * 2 + [1.0 / cfg.speed_scale] * 2
        self.register_buffer("goal_vel_scale", torch.tensor(scale, dtype=torch.float32), persistent=False)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def initial_state(self, batch: int, device=None) -> Tensor:
        """Zero state ``[B, 2 * n_rays + 1]``: no scans seen yet."""
        return torch.zeros(batch, (SCANS - 1) * self.cfg.num_rays + 1, device=device)

    def _stack(self, lidar: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
        """The stacked scans ``[B, 3, n_rays]`` (newest first) and the next state."""
        R = self.cfg.num_rays
        seen = h[:, -1:] > 0.5  # [B, 1]
        older = torch.where(seen, h[:, :-1], lidar.repeat(1, SCANS - 1))  # [B, 2R]: t-1, t-2
        stack = torch.cat([lidar, older], -1).view(-1, SCANS, R)
        h_new = torch.cat([lidar, older[:, :R], torch.ones_like(h[:, -1:])], -1)
        return stack, h_new

    def _heads(self, stack: Tensor, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        x = self.scans(stack)
        x = relu(self.joint(torch.cat([x, state[..., GOAL_VEL] * self.goal_vel_scale], -1)))
        mean = squashed_mean(self.actor(x).float(), state, self.cfg.mean_squash)
        value = self.critic(x).float().squeeze(-1)
        return mean, self.log_std.expand_as(mean), value

    def forward(self, lidar, state, nodes, mask, h=None, *, deterministic_mask=None, gumbel_noise=None) -> NetOutput:
        """One step for ``B`` agents (see :meth:`HamronNet.forward
        <hamron.policy.hamron_net.HamronNet.forward>`)."""
        if h is None:
            h = self.initial_state(lidar.shape[0], lidar.device)
        stack, h_new = self._stack(lidar, h)
        mean, log_std, value = self._heads(stack, state)
        return NetOutput(mean, log_std, value, h_new)

    def forward_sequence(
        self, lidar, state, nodes, mask, h0, starts, *, deterministic_mask=None, gumbel_noise=None
    ) -> NetOutput:
        """Unroll over ``T`` steps (see :meth:`HamronNet.forward_sequence
        <hamron.policy.hamron_net.HamronNet.forward_sequence>`): the stacks are built step by
        step (cheap copies), the network runs once over all T*B of them."""
        T, B = lidar.shape[:2]
        h, stacks = h0, []
        for lidar_t, start_t in zip(lidar.unbind(0), starts.bool().unbind(0), strict=True):
            stack, h = self._stack(lidar_t, torch.where(start_t.unsqueeze(-1), 0.0, h))
            stacks.append(stack)
        mean, log_std, value = self._heads(torch.cat(stacks), state.reshape(T * B, -1))
        return NetOutput(mean.view(T, B, 2), log_std.view(T, B, 2), value.view(T, B), h)
