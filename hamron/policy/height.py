"""The HEIGHT baseline after Liu et al. [5] (arXiv 2411.12150; paper Table I): attention over the
detected crowd, a LiDAR encoder for the obstacles, a GRU.

Per agent::

    state [B, STATE_DIM] --linear--> robot embedding r ----------------------------------------+
    others [B, N-1, 4] (position, velocity) --embed--> human-human self-attention (8 heads)     |
      --linear--> human embeddings h_j --> robot-human attention (query r) --> sum_j a_j h_j ---+
    lidar [B, n_rays] --4 strided 1D convs--> LiDAR embedding ------------------------------------+
                                                               concat --> linear --> GRU --> actor, critic

Layer sizes are those of HEIGHT's public configuration (robot and human embeddings 64,
self-attention 128 wide with 8 heads, robot-human attention 128, LiDAR embedding 64 after convs
of 16/32/32/32 filters, GRU 128, actor and critic MLPs of 2 x 256 tanh units).

Choices, and why:

- **No robot node type.** HEIGHT models humans and obstacles, not other robots: every detected
  node but the ego (robots and humans alike) enters as a "human" with its position and velocity
  in the ego's frame. With several robots, detected robots are humans to it (docs/training.md).
- **Velocity** is the constant-velocity prediction's first step over the time step,
  ``(p1 - p0) / dt``: the velocity estimate the detector made.
- **Masking.** Invisible nodes are zeroed on entry and excluded from both attentions (their
  weights are 0, so nothing depends on their order or on extra padded nodes); with no node
  detected the crowd term is 0.
- **Action mean** as HAMRON's: ``pref_speed * tanh(raw)``, a Gaussian with a learned log-std.
- The attention weights of the robot-human layer are returned as ``attention`` (ego column 0)
  and the detected nodes as ``keep``, which the sandbox draws as HAMRON's edges.
"""

from __future__ import annotations

import math

import torch
from pydantic import Field
from torch import Tensor, nn

from hamron.policy.layers import (
    GRUCore,
    LidarEncoder,
    NetConfig,
    NetOutput,
    StateEncoder,
    layer,
    relu,
    squashed_mean,
)
from hamron.sim.observation import NODE_TRAJ_START

MASKED = -1e9  # a finite score for masked keys: an agent that detects nothing gets no NaN


class HeightConfig(NetConfig):
    """Sizes and input scales of :class:`HeightNet`."""

    node_dim: int = Field(16, ge=NODE_TRAJ_START + 4, description="Node feature width F (needs p0 and p1).")
    dt: float = Field(0.25, gt=0, description="Time step of the detector's prediction (s): velocity = (p1 - p0) / dt.")

    robot_embed: int = Field(64, ge=1, description="Robot-state embedding width.")
    human_embed: int = Field(64, ge=1, description="Human embedding width (after the self-attention).")
    self_attn: int = Field(128, ge=1, description="Width of the human-human self-attention.")
    self_attn_heads: int = Field(8, ge=1, description="Heads of the self-attention (must divide self_attn).")
    rh_attn: int = Field(128, ge=1, description="Width of the robot-human attention's query and keys.")
    lidar_channels: tuple[int, int, int, int] = Field((16, 32, 32, 32), description="LiDAR conv filters.")
    lidar_kernels: tuple[int, int, int, int] = Field((10, 5, 5, 5), description="LiDAR conv kernel sizes.")
    lidar_strides: tuple[int, int, int, int] = Field((2, 2, 2, 2), description="LiDAR conv strides.")
    lidar_features: int = Field(64, ge=1, description="LiDAR embedding width.")
    gru_hidden: int = Field(128, ge=1, description="GRU hidden size (also the width of the layer before it).")
    head_hidden: int = Field(256, ge=1, description="Width of the actor's and the critic's two tanh layers.")


def tanh_mlp(i: int, hidden: int, out: int, gain: float) -> nn.Sequential:
    return nn.Sequential(layer(i, hidden), nn.Tanh(), layer(hidden, hidden), nn.Tanh(), layer(hidden, out, gain))


class HeightNet(nn.Module):
    """HEIGHT actor-critic; the interface of :class:`~hamron.policy.hamron_net.HamronNet`
    (``gumbel_noise`` is accepted and ignored)."""

    def __init__(self, cfg: HeightConfig | None = None):
        super().__init__()
        cfg = cfg or HeightConfig()
        if cfg.self_attn % cfg.self_attn_heads:
            raise ValueError("self_attn_heads must divide self_attn")
        self.cfg = cfg
        A = cfg.self_attn
        self.robot_enc = StateEncoder(cfg.distance_scale, cfg.speed_scale, (cfg.robot_embed,))
        self.human_in = layer(4, A)
        self.q, self.k, self.v = (layer(A, A, gain=1.0) for _ in range(3))
        self.attn_out = layer(A, A, gain=1.0)
        self.human_out = layer(A, cfg.human_embed)
        self.rh_q = layer(cfg.robot_embed, cfg.rh_attn, gain=1.0)
        self.rh_k = layer(cfg.human_embed, cfg.rh_attn, gain=1.0)
        self.lidar_enc = LidarEncoder(
            cfg.num_rays,
            cfg.lidar_max_range,
            cfg.lidar_channels,
            cfg.lidar_kernels,
            cfg.lidar_strides,
            cfg.lidar_features,
        )
        self.joint = layer(cfg.robot_embed + cfg.human_embed + cfg.lidar_features, cfg.gru_hidden)
        self.gru = GRUCore(cfg.gru_hidden, cfg.gru_hidden)
        self.actor = tanh_mlp(cfg.gru_hidden, cfg.head_hidden, 2, gain=0.01)
        self.critic = tanh_mlp(cfg.gru_hidden, cfg.head_hidden, 1, gain=1.0)
        self.log_std = nn.Parameter(torch.full((2,), cfg.log_std_init))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def initial_state(self, batch: int, device=None) -> Tensor:
        return torch.zeros(batch, self.cfg.gru_hidden, device=device)

    def _crowd(self, nodes: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``nodes [M, N, F]``, ``mask [M, N]`` -> ``[M, human_embed]`` (the attention-weighted
        sum over the detected nodes 1..N-1) and the robot-human attention and detected mask
        ``[M, N]`` (ego column 0)."""
        cfg = self.cfg
        M, N, _ = nodes.shape
        vis = mask[:, 1:].bool()  # [M, K]
        visf = vis.to(torch.float32)
        others = torch.where(vis.unsqueeze(-1), nodes[:, 1:], 0.0)  # hidden nodes' features (even NaN) zeroed
        p0 = others[..., NODE_TRAJ_START : NODE_TRAJ_START + 2]
        p1 = others[..., NODE_TRAJ_START + 2 : NODE_TRAJ_START + 4]
        x = torch.cat([p0 / cfg.distance_scale, (p1 - p0) / (cfg.dt * cfg.speed_scale)], -1)  # [M, K, 4]
        e = relu(self.human_in(x))  # [M, K, A]
        heads, K = cfg.self_attn_heads, N - 1
        dh = cfg.self_attn // heads
        # Heads folded into the batch: [M * heads, K, dh]. Scores are laid out [., K_j, K_i] and
        # normalised over dim 1, as HamronNet's: softmax over a short last axis is slow on CPU
        # (and a fused attention kernel was slower still for 15 keys).
        fold = lambda t: t.view(M, K, heads, dh).transpose(1, 2).reshape(M * heads, K, dh)  # noqa: E731
        q, k, v = fold(self.q(e)), fold(self.k(e)), fold(self.v(e))
        key_bias = torch.where(vis, 0.0, MASKED).repeat_interleave(heads, 0).unsqueeze(-1)  # [M * heads, K_j, 1]
        scores = torch.baddbmm(key_bias.to(q.dtype), k, q.transpose(1, 2), alpha=1.0 / math.sqrt(dh))
        att = torch.softmax(scores.float(), dim=1).to(v.dtype)  # [M * heads, K_j, K_i]
        z = torch.bmm(att.transpose(1, 2), v)  # [M * heads, K_i, dh]
        z = z.view(M, heads, K, dh).transpose(1, 2).reshape(M, K, cfg.self_attn)  # [M, K, A]
        h = relu(self.human_out(self.attn_out(z)))  # [M, K, human_embed]
        return h, vis, visf

    def _encode(self, lidar, state, nodes, mask) -> tuple[Tensor, Tensor, Tensor]:
        """Everything before the GRU on a flat batch ``[M]``: ``[M, gru_hidden]``, attention, keep."""
        robot = self.robot_enc(state)  # [M, robot_embed]
        h, vis, visf = self._crowd(nodes, mask)
        s = torch.bmm(self.rh_k(h), self.rh_q(robot).unsqueeze(-1)).squeeze(-1).float() / math.sqrt(self.cfg.rh_attn)
        alpha = torch.softmax(s.masked_fill(~vis, MASKED), -1) * visf  # [M, K]; all 0 with nothing detected
        crowd = torch.bmm(alpha.unsqueeze(1).to(h.dtype), h).squeeze(1)  # [M, human_embed]
        joint = relu(self.joint(torch.cat([robot, crowd, self.lidar_enc(lidar)], -1)))
        zero = alpha.new_zeros(alpha.shape[0], 1)
        return joint, torch.cat([zero, alpha], -1), torch.cat([zero + 1.0, visf], -1)

    def _heads(self, h: Tensor, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mean = squashed_mean(self.actor(h).float(), state, self.cfg.mean_squash)
        return mean, self.log_std.expand_as(mean), self.critic(h).float().squeeze(-1)

    def forward(self, lidar, state, nodes, mask, h=None, *, deterministic_mask=None, gumbel_noise=None) -> NetOutput:
        """One step for ``B`` agents (see :meth:`HamronNet.forward
        <hamron.policy.hamron_net.HamronNet.forward>`)."""
        if h is None:
            h = self.initial_state(lidar.shape[0], lidar.device)
        joint, attention, keep = self._encode(lidar, state, nodes, mask)
        h_new = self.gru.step(self.gru.input_proj(joint), h)
        mean, log_std, value = self._heads(h_new, state)
        return NetOutput(mean, log_std, value, h_new, attention, keep)

    def forward_sequence(
        self, lidar, state, nodes, mask, h0, starts, *, deterministic_mask=None, gumbel_noise=None
    ) -> NetOutput:
        """Unroll over ``T`` steps (see :meth:`HamronNet.forward_sequence
        <hamron.policy.hamron_net.HamronNet.forward_sequence>`)."""
        T, B = lidar.shape[:2]
        flat = lambda a: a.reshape(T * B, *a.shape[2:])  # noqa: E731
        joint, attention, keep = self._encode(flat(lidar), flat(state), flat(nodes), flat(mask))
        hseq, h = self.gru.unroll(self.gru.input_proj(joint).view(T, B, -1), h0, starts.bool())
        mean, log_std, value = self._heads(hseq, state)
        unflat = lambda a: a.view(T, B, *a.shape[1:])  # noqa: E731
        return NetOutput(mean, log_std, value, h, unflat(attention), unflat(keep))
