"""Building blocks shared by the policy networks (HAMRON, LiDAR-Nav, HEIGHT), and what every
network returns.

Every network maps one step of observations for a flat agent axis ``[B]`` (``forward``) or a
rollout's ``[T, B]`` (``forward_sequence``, the PPO update) to a :class:`NetOutput`, and carries a
recurrent state ``[B, H]`` that the caller zeroes where an agent was reset
(:mod:`hamron.policy.networks` lists them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from hamron.sim.config import SimConfig
from hamron.sim.observation import STATE_DIM, STATE_FIELDS, S, node_dim


class NetConfig(BaseModel):
    """What every network's config holds: the input widths and scales that must match the
    simulator (:meth:`from_sim` fills them) and the Gaussian head's settings. Each architecture's
    config adds its layer sizes."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # NaN or inf is refused by name

    num_rays: int = Field(230, ge=1, description="LiDAR rays per scan (input width).")
    lidar_max_range: float = Field(6.0, gt=0, description="LiDAR max range (m); ranges are divided by it.")
    distance_scale: float = Field(6.0, gt=0, description="Lengths (goal, positions, node trajectories, radii) are divided by it (m).")
    speed_scale: float = Field(1.0, gt=0, description="Speeds (velocity, preferred speed) are divided by it (m/s).")
    mean_squash: Literal["tanh", "linear"] = Field(
        "tanh", description="'tanh': mean = pref_speed * tanh(raw); 'linear': mean = raw (clip downstream)."
    )
    log_std_init: float = Field(-0.5, description="Initial log-std of the Gaussian over (vx, vy) (log m/s).")

    @classmethod
    def from_sim(cls, sim: SimConfig, **overrides):
        """Input widths and scales from the simulator (those of them this config has: ``node_dim``
        and ``dt`` too where it reads nodes); any field can be overridden."""
        inputs = dict(
            num_rays=sim.lidar.num_rays,
            node_dim=node_dim(sim.detection.horizon),
            lidar_max_range=sim.lidar.max_range,
            distance_scale=sim.detection.max_range,
            speed_scale=sim.robot.pref_speed,
            dt=sim.dt,
        )
        return cls(**({k: v for k, v in inputs.items() if k in cls.model_fields} | overrides))


class NetOutput(NamedTuple):
    """What a network's ``forward`` returns (leading shape ``[B]``; ``[T, B]`` from
    ``forward_sequence``, except ``h_new`` which is always the last ``[B, H]``). The graph
    fields are None for a network that has no such thing (LiDAR-Nav sees no nodes)."""

    mean: Tensor  # [..., 2] action mean, robot frame (m/s)
    log_std: Tensor  # [..., 2] log-std (state-independent, broadcast)
    value: Tensor  # [...] critic value
    h_new: Tensor  # [B, H] recurrent state after the (last) step
    attention: Tensor | None = None  # [..., N] the ego's attention over the nodes (ego column: its own share)
    keep: Tensor | None = None  # [..., N] 0/1: the node takes part in what the ego attends to
    keep_prob: Tensor | None = None  # [..., N] probability of keep (HAMRON's interaction filter)
    gumbel_noise: Tensor | None = None  # [..., N, 2] noise used for the keep mask (HAMRON, stochastic mode)

    def dist(self) -> torch.distributions.Normal:
        """Diagonal Gaussian over (vx, vy); sum ``log_prob(a)`` over the last axis."""
        return torch.distributions.Normal(self.mean, self.log_std.exp())


class ReLUGradFromOutput(torch.autograd.Function):
    """ReLU whose backward multiplies the gradient by ``sign(output)`` (1 where the output is
    positive, 0 where it is 0): float arithmetic on the saved output, with no boolean mask."""

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        y = x.clamp_min(0.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (y,) = ctx.saved_tensors
        return grad * y.sign()


def relu(x: Tensor) -> Tensor:
    """``F.relu``, except in a ``torch.compile``'d graph that is differentiated, where the
    backward is :class:`ReLUGradFromOutput`'s. ReLU's own backward keeps a boolean mask per
    activation, and inductor's CPU kernels load and store boolean tensors about 10x slower
    than float ones on AVX2 (1.3 ms against 0.1 for one [512 x 18, 32] mask); there, the
    compiled update was 1.37-1.45x faster without them (docs/performance.md). The forward is the
    same; the gradient too, but where an infinite or NaN gradient meets a zero output (NaN
    instead of 0). Eager code keeps ``F.relu``: a Python autograd function costs more there."""
    if torch.compiler.is_compiling() and torch.is_grad_enabled():
        return ReLUGradFromOutput.apply(x)
    return F.relu(x)


class ReLU(nn.Module):
    """:func:`relu` as a module (for ``nn.Sequential``); no parameters, so state-dict keys are
    those of ``nn.ReLU``."""

    def forward(self, x: Tensor) -> Tensor:
        return relu(x)


def layer(i: int, o: int, gain: float = math.sqrt(2)) -> nn.Linear:
    """Linear layer with orthogonal init and zero bias (the usual PPO initialisation)."""
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, gain)
    nn.init.zeros_(lin.bias)
    return lin


def squashed_mean(raw: Tensor, state: Tensor, squash: str) -> Tensor:
    """The action mean from the actor's raw output: ``pref_speed * tanh(raw)`` ("tanh": the
    mean stays inside the +-pref_speed box) or ``raw`` ("linear")."""
    return torch.tanh(raw) * state[..., S["pref_speed"], None] if squash == "tanh" else raw


class LidarEncoder(nn.Module):
    """``[M, C, n_rays]`` ranges (m; ``C`` scans, e.g. the last 3) -> ``[M, features]``: strided
    1D convs with ReLU, then a linear layer with ReLU. Ranges are divided by ``max_range`` and
    clipped to [0, 1].

    The 1D convs are run as ``(1, k)`` 2D convs in channels-last layout: oneDNN's kernels for
    that layout beat ``Conv1d`` on CPU, forward and backward (``docs/performance.md``).
    """

    def __init__(
        self,
        num_rays: int,
        max_range: float,
        channels: Sequence[int],
        kernels: Sequence[int],
        strides: Sequence[int],
        features: int,
        in_channels: int = 1,
    ):
        super().__init__()
        self.inv_range = 1.0 / max_range
        self.num_rays, self.in_channels = num_rays, in_channels
        convs: list[nn.Module] = []
        c_in, length = in_channels, num_rays
        for c, k, s in zip(channels, kernels, strides, strict=True):
            conv = nn.Conv2d(c_in, c, (1, k), stride=(1, s))
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)
            convs.append(conv)
            c_in, length = c, (length - k) // s + 1
            if length < 1:
                raise ValueError(f"LiDAR of {num_rays} rays is too short for the conv stack")
        self.convs = nn.ModuleList(convs).to(memory_format=torch.channels_last)
        self.out_len = length
        self.out = layer(c_in * length, features)

    @classmethod
    def of(cls, cfg) -> LidarEncoder:
        """The encoder a config's ``lidar_channels``, ``lidar_kernels``, ``lidar_strides`` and
        ``lidar_features`` describe (one scan)."""
        return cls(cfg.num_rays, cfg.lidar_max_range, cfg.lidar_channels, cfg.lidar_kernels, cfg.lidar_strides, cfg.lidar_features)

    def forward(self, lidar: Tensor) -> Tensor:
        """``lidar [M, n_rays]`` (one scan) or ``[M, C, n_rays]``."""
        M = lidar.shape[0]
        x = (lidar * self.inv_range).clamp(0.0, 1.0)  # in [0, 1]
        x = x.view(M, self.in_channels, 1, self.num_rays).contiguous(memory_format=torch.channels_last)
        for conv in self.convs:
            x = relu(conv(x))  # [M, C, 1, L], stored as [M, 1, L, C]
        # Flatten in storage order (ray-major, channel-minor): a view, not a copy.
        x = x.permute(0, 2, 3, 1).reshape(M, -1)  # [M, L * C]
        return relu(self.out(x))


class StateEncoder(nn.Module):
    """``[M, STATE_DIM]`` intrinsic state -> ``[M, widths[-1]]``: an MLP with ReLU after every
    layer. Lengths are divided by ``distance_scale``, speeds by ``speed_scale``; yaw cos/sin are
    left as they are."""

    SPEEDS = frozenset({"vel_x", "vel_y", "pref_speed"})
    UNITLESS = frozenset({"yaw_cos", "yaw_sin"})

    def __init__(self, distance_scale: float, speed_scale: float, widths: Sequence[int]):
        super().__init__()
        self.register_buffer("scale", state_scale(distance_scale, speed_scale), persistent=False)
        mods: list[nn.Module] = []
        w_in = STATE_DIM
        for w in widths:
            mods += [layer(w_in, w), ReLU()]
            w_in = w
        self.mlp = nn.Sequential(*mods)

    def forward(self, state: Tensor) -> Tensor:
        return self.mlp(state * self.scale)


def state_scale(distance_scale: float, speed_scale: float) -> Tensor:
    """``[STATE_DIM]`` factors that bring each state field to order 1 (see :class:`StateEncoder`)."""
    scale = [
        1.0 if f in StateEncoder.UNITLESS else 1.0 / speed_scale if f in StateEncoder.SPEEDS else 1.0 / distance_scale
        for f in STATE_FIELDS
    ]
    return torch.tensor(scale, dtype=torch.float32)


class GRUCore(nn.Module):
    """A GRU cell with :class:`torch.nn.GRUCell`'s equations, split so that the input
    projection of a whole sequence is one matmul (see :meth:`input_proj`)."""

    def __init__(self, input_size: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.weight_ih = nn.Parameter(torch.empty(3 * hidden, input_size))
        self.weight_hh = nn.Parameter(torch.empty(3 * hidden, hidden))
        self.bias_ih = nn.Parameter(torch.zeros(3 * hidden))
        self.bias_hh = nn.Parameter(torch.zeros(3 * hidden))
        for w in (self.weight_ih, self.weight_hh):
            for chunk in w.data.chunk(3, 0):
                nn.init.orthogonal_(chunk)

    def input_proj(self, x: Tensor) -> Tensor:
        """``[..., input_size] -> [..., 3H]`` (gates r, z, n)."""
        return F.linear(x, self.weight_ih, self.bias_ih)

    def step(self, gi: Tensor, h: Tensor) -> Tensor:
        """One step from a projected input ``gi [B, 3H]`` and hidden ``h [B, H]``."""
        gh = F.linear(h, self.weight_hh, self.bias_hh)
        i_r, i_z, i_n = gi.chunk(3, -1)
        h_r, h_z, h_n = gh.chunk(3, -1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return n + z * (h - n)  # = (1 - z) * n + z * h

    def unroll(self, gi: Tensor, h0: Tensor, starts: Tensor) -> tuple[Tensor, Tensor]:
        """Run the projected inputs ``gi [T, B, 3H]`` from ``h0 [B, H]``, zeroing the state of the
        agents reset just before step t (``starts [T, B]`` bool): the states ``[T, B, H]`` and
        the last one ``[B, H]``."""
        keepf = (~starts).unsqueeze(-1).to(h0.dtype)  # [T, B, 1]
        h, hs = h0, []
        # unbind, not gi[t]: each select's backward would zero-fill a whole [T, B, 3H] tensor.
        for gi_t, keep_t in zip(gi.unbind(0), keepf.unbind(0), strict=True):
            h = self.step(gi_t, h * keep_t)
            hs.append(h)
        return torch.stack(hs), h
