"""The HAMRON actor-critic network (paper section II-B).

One observation o = {LiDAR l, intrinsic state w, interaction graph G} per agent, batched over a
flat agent axis ``B`` (environments x robots)::

    lidar [B, n_rays] --1D CNN (4 layers, kernels 7/5/5/3)--> lidar features ---------------+
    state [B, STATE_DIM] --MLP--> state features -------------------------------------------+
    nodes [B, N, F], mask [B, N]                                                            |
      --node MLP--> GAT 1 (all pairs i <- j, masked) --> Gumbel keep/drop per edge ego <- j  |
      --> sparse graph G_s --> GAT 2 (ego <- kept j) --> ego embedding ----------------------+
                                                                                   concat  |
                                                     h [B, H] --> GRU --> h_new --> actor, critic

Choices the paper leaves open, and ours:

- **Attention.** Both GAT layers are scaled dot-product attention (a "transformer" flavour of
  GAT; ``gat_heads`` heads, 1 by default) over the padded node set, masked by hand: dense
  masked attention beat a sparse graph library (torch-geometric's GATConv) on CPU
  (``docs/performance.md``). Layer 1 runs over all pairs (i <- j) so that every node
  sees its neighbours; layer 2 is only evaluated for the ego query, since the policy reads only
  the ego node of the crowd graph (the other rows of G_c would be computed and thrown away).
- **Interaction filter.** One (keep, drop) logit pair per edge ego <- j from an MLP over the
  edge's end-point features [h1_ego, h1_j]. Training: hard Gumbel-softmax, straight-through
  gradients. Evaluation: argmax of the logits (still straight-through, so a loss on a
  deterministic forward also reaches the filter). Invisible nodes are never kept; the ego
  self-edge is always kept. The (hard, 0/1) keep mask enters layer 2 multiplicatively,
  ``alpha_j = keep_j exp(e_j) / sum_k keep_k exp(e_k)``, so the straight-through gradient
  tells each dropped edge what keeping it would have done.
- **Gumbel noise can be passed in** (``gumbel_noise [..., N, 2]``) and is returned in the
  output: a rollout can store the noise it drew so that the PPO update re-evaluates its actions
  under the very same sparse graph (and tests can check stochastic mode exactly).
- **Order and padding.** Nothing depends on the order of nodes 1..N-1 or on extra masked nodes:
  masked nodes are zeroed on entry, excluded from every softmax and never kept.
- **Action mean.** ``mean_squash="tanh"`` (default): ``mean = pref_speed * tanh(raw)``, so the
  mean stays inside the +-pref_speed box for any robot speed; the Gaussian sample is *not*
  squashed — clip it to norm <= pref_speed when executing, and compute PPO log-probs on the
  unclipped sample (as CleanRL does). ``"linear"`` leaves the mean unbounded.
  The log-std is a learned, state-independent vector ``[2]``.
- **GRU.** Our own cell (:class:`~hamron.policy.layers.GRUCore`) with the same equations as
  :class:`torch.nn.GRUCell`, so that the input projection of a whole sequence runs as one
  matmul over T*B and only the hidden-state projection is sequential.

Speed (the PPO update dominates training; see ``bench/net_bench.py``): the encoders run once over
all T*B samples; the 1D convs run channels-last; attention scores are laid out with keys on dim 1
(softmax over a short last axis is slow on CPU); q/k/v are separate layers (contiguous for bmm);
a 2-class softmax is a sigmoid; and no per-step ``x[t]`` or repeated ``x[:, 0]`` selects (each
select's backward zero-fills the whole source tensor). The defaults are sized for a 2-core CPU.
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
    ReLU,
    StateEncoder,
    layer,
    relu,
    squashed_mean,
)
from hamron.sim.observation import NODE_RADIUS, NODE_TRAJ_START

# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------


class HamronNetConfig(NetConfig):
    """Sizes and input scales of :class:`HamronNet`. Lean defaults (~0.2M parameters) so that a
    PPO update is fast on a 2-core CPU (``bench/net_bench.py`` times other sizes with ``--set``). Build it from a simulator config with :meth:`from_sim`."""

    node_dim: int = Field(16, ge=NODE_TRAJ_START + 2, description="Node feature width F.")

    # LiDAR encoder: 4 conv layers, multi-scale kernels, strides shrink the scan.
    lidar_channels: tuple[int, int, int, int] = Field((8, 16, 32, 32), description="Conv output channels.")
    lidar_kernels: tuple[int, int, int, int] = Field((7, 5, 5, 3), description="Conv kernel sizes.")
    lidar_strides: tuple[int, int, int, int] = Field(
        (3, 2, 2, 2), description="Conv strides (230 rays -> 75 -> 36 -> 16 -> 7 positions)."
    )
    lidar_features: int = Field(128, ge=1, description="LiDAR feature width (linear layer after the convs).")

    # Intrinsic state encoder.
    state_hidden: int = Field(64, ge=1, description="Hidden width of the state MLP.")
    state_features: int = Field(64, ge=1, description="State feature width.")

    # Interaction filter and crowd graph.
    node_embed: int = Field(32, ge=1, description="Node embedding width D (both GAT layers); cost grows ~D^2 per node.")
    gat_heads: int = Field(1, ge=1, description="Attention heads per GAT layer (must divide node_embed); 2 cost ~1.6x.")
    keep_hidden: int = Field(32, ge=1, description="Hidden width of the keep/drop logit MLP.")
    gumbel_tau: float = Field(1.0, gt=0, description="Gumbel-softmax temperature (training mode).")
    keep_bias_init: float = Field(
        1.0, description="Initial keep-minus-drop logit: > 0 starts with most visible edges kept."
    )

    # Recurrent core and heads.
    gru_hidden: int = Field(128, ge=1, description="GRU hidden size H.")
    head_hidden: int = Field(64, ge=1, description="Hidden width of the actor and critic MLPs.")


def sample_gumbel(shape, generator: torch.Generator | None = None, device=None) -> Tensor:
    """Standard Gumbel noise ``-log(-log U)`` (float32), e.g. for ``gumbel_noise [..., N, 2]``."""
    u = torch.rand(shape, generator=generator, device=device).clamp(1e-10, 1.0 - 1e-7)
    return -torch.log(-torch.log(u))


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# The network
# --------------------------------------------------------------------------------------------


class HamronNet(nn.Module):
    """HAMRON actor-critic, batched over a flat agent axis. See the module docstring."""

    def __init__(self, cfg: HamronNetConfig | None = None):
        super().__init__()
        cfg = cfg or HamronNetConfig()
        if cfg.node_embed % cfg.gat_heads:
            raise ValueError("gat_heads must divide node_embed")
        self.cfg = cfg
        D, heads = cfg.node_embed, cfg.gat_heads
        self.heads, self.dh = heads, D // heads

        self.lidar_enc = LidarEncoder.of(cfg)
        self.state_enc = StateEncoder(cfg.distance_scale, cfg.speed_scale, (cfg.state_hidden, cfg.state_features))

        # Node input: type one-hot, radius, trajectory (scaled), plus |p0| (scaled).
        node_in = cfg.node_dim + 1
        self.node_mlp = nn.Sequential(layer(node_in, D), ReLU(), layer(D, D), ReLU())
        # GAT 1 (all pairs). Separate q/k/v layers: contiguous outputs for bmm, and no
        # slice backward (each would zero-fill a [M, N, 3D] gradient).
        self.q1, self.k1, self.v1 = (layer(D, D, gain=1.0) for _ in range(3))
        self.o1 = layer(D, D)
        # Keep/drop logits per edge ego <- j: MLP over [h1_ego, h1_j], with its first layer
        # split so the ego half is computed once per agent, not once per node.
        self.keep_j = layer(D, cfg.keep_hidden)
        self.keep_ego = nn.Linear(D, cfg.keep_hidden, bias=False)
        nn.init.orthogonal_(self.keep_ego.weight, math.sqrt(2))
        self.keep_out = layer(cfg.keep_hidden, 2, gain=0.01)
        with torch.no_grad():  # p(keep) starts near sigmoid(keep_bias_init)
            self.keep_out.bias[0] = cfg.keep_bias_init
        # GAT 2 (ego query over the kept nodes).
        self.q2, self.k2, self.v2 = (layer(D, D, gain=1.0) for _ in range(3))
        self.o2 = layer(D, D)

        joint = D + cfg.lidar_features + cfg.state_features
        self.gru = GRUCore(joint, cfg.gru_hidden)
        H = cfg.gru_hidden
        self.actor = nn.Sequential(layer(H, cfg.head_hidden), ReLU(), layer(cfg.head_hidden, 2, 0.01))
        self.critic = nn.Sequential(layer(H, cfg.head_hidden), ReLU(), layer(cfg.head_hidden, 1, 1.0))
        self.log_std = nn.Parameter(torch.full((2,), cfg.log_std_init))

        self.register_buffer(
            "node_scale",
            torch.tensor(
                [1.0] * NODE_RADIUS + [1.0 / cfg.distance_scale] * (cfg.node_dim - NODE_RADIUS),
                dtype=torch.float32,
            ),
            persistent=False,
        )

    # ---- encoders --------------------------------------------------------------------------

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def _graph(
        self, nodes: Tensor, mask: Tensor, deterministic: bool, noise: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None]:
        """Interaction filter + crowd graph. ``nodes [M, N, F]``, ``mask [M, N]`` ->
        ego embedding ``[M, D]``, attention, keep, keep_prob ``[M, N]``, noise ``[M, N, 2]``."""
        M, N, _ = nodes.shape
        heads, dh = self.heads, self.dh
        scale = 1.0 / math.sqrt(dh)
        # Node 0 always takes part (it is the ego; forcing it also keeps an inactive agent's
        # all-False mask from producing an empty softmax).
        ego_col = torch.zeros(N, dtype=torch.bool, device=nodes.device)
        ego_col[0] = True
        mask = mask | ego_col
        maskf = mask.to(torch.float32)

        # Zero hidden nodes so that their features (even NaN) cannot leak into anything.
        x = torch.where(mask.unsqueeze(-1), nodes, 0.0) * self.node_scale  # [M, N, F]
        p0 = x[..., NODE_TRAJ_START : NODE_TRAJ_START + 2]
        x = torch.cat([x, p0.norm(dim=-1, keepdim=True)], -1)  # [M, N, F + 1]
        x = self.node_mlp(x)  # [M, N, D]

        # GAT 1: every node i attends over the visible nodes j. Scores are laid out
        # [M, N_j, N_i] and normalised over dim 1: softmax over a short last axis vectorises
        # badly on CPU (docs/performance.md). Heads are column slices, which BLAS takes as they are.
        q, k, v = self.q1(x), self.k1(x), self.v1(x)  # [M, N, D] each
        key_bias = torch.where(mask, 0.0, float("-inf")).unsqueeze(-1)  # [M, N_j, 1]
        msgs, attention = [], 0.0
        for hd in range(heads):
            sl = slice(hd * dh, (hd + 1) * dh)
            scores = torch.baddbmm(key_bias, k[..., sl], q[..., sl].transpose(1, 2), alpha=scale)
            att = torch.softmax(scores.float(), dim=1)  # [M, N_j, N_i]; masked j exactly 0
            msgs.append(torch.bmm(att.transpose(1, 2).to(v.dtype), v[..., sl]))  # [M, N_i, dh]
            attention = attention + att[:, :, 0]  # the ego's (i = 0) attention over j
        attention = attention / heads  # [M, N]
        msg = torch.cat(msgs, -1) if heads > 1 else msgs[0]  # [M, N, D]
        h1 = x + relu(self.o1(msg))  # [M, N, D]
        h1_ego = h1[:, 0]  # [M, D]; one select (each select's backward zero-fills [M, N, D])

        # Interaction filter: (keep, drop) logits per edge ego <- j.
        hid = relu(self.keep_j(h1) + self.keep_ego(h1_ego).unsqueeze(1))  # [M, N, K]
        logits = self.keep_out(hid).float()  # [M, N, 2]
        # Two classes: softmax(l)[keep] = sigmoid(l_keep - l_drop), much cheaper on CPU.
        probs_keep = torch.sigmoid(logits[..., 0] - logits[..., 1])  # [M, N]
        if deterministic:
            soft_keep, noise = probs_keep, None
        else:
            if noise is None:
                noise = sample_gumbel(logits.shape, device=logits.device)
            z = logits + noise
            soft_keep = torch.sigmoid((z[..., 0] - z[..., 1]) / self.cfg.gumbel_tau)
        hard = (soft_keep >= 0.5).to(soft_keep.dtype)  # [M, N] 1 = keep (argmax)
        keep = hard + (soft_keep - soft_keep.detach())  # straight-through
        keep = torch.where(ego_col, 1.0, keep * maskf)  # ego kept, invisible dropped
        keep_prob = torch.where(ego_col, 1.0, probs_keep * maskf)

        # GAT 2: the ego's query over the kept nodes of the sparse graph.
        q2 = self.q2(h1_ego)  # [M, D]
        k2, v2 = self.k2(h1), self.v2(h1)  # [M, N, D]
        kept = keep.detach() > 0.5  # [M, N]
        outs = []
        for hd in range(heads):
            sl = slice(hd * dh, (hd + 1) * dh)
            e = torch.bmm(k2[..., sl], q2[:, sl, None]).squeeze(-1).float() * scale  # [M, N]
            m = e.detach().masked_fill(~kept, float("-inf")).amax(-1, keepdim=True)  # ego: finite
            # Weight by keep (not a boolean mask) so the straight-through gradient reaches the
            # filter; the clamp keeps exp finite for dropped edges, whose weight is 0 * finite.
            w = torch.exp((e - m).clamp(max=20.0)) * keep  # [M, N]
            alpha = w / w.sum(-1, keepdim=True)
            outs.append(torch.bmm(alpha.unsqueeze(1).to(v2.dtype), v2[..., sl]).squeeze(1))
        out2 = torch.cat(outs, -1) if heads > 1 else outs[0]  # [M, D]
        ego = h1_ego + relu(self.o2(out2))  # [M, D]
        return ego, attention, keep, keep_prob, noise

    def _encode(self, lidar, state, nodes, mask, deterministic, noise):
        """Everything before the GRU, on a flat batch ``[M]``: joint features ``[M, J]`` etc."""
        ego, attention, keep, keep_prob, noise = self._graph(nodes, mask, deterministic, noise)
        joint = torch.cat([ego, self.lidar_enc(lidar), self.state_enc(state)], -1)
        return joint, attention, keep, keep_prob, noise

    def _heads(self, h: Tensor, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mean = squashed_mean(self.actor(h).float(), state, self.cfg.mean_squash)  # [..., 2]
        value = self.critic(h).float().squeeze(-1)
        return mean, self.log_std.expand_as(mean), value

    def _mode(self, deterministic_mask: bool | None) -> bool:
        return (not self.training) if deterministic_mask is None else deterministic_mask

    # ---- public API ------------------------------------------------------------------------

    def initial_state(self, batch: int, device=None) -> Tensor:
        """Zero hidden state ``[B, H]``."""
        return torch.zeros(batch, self.cfg.gru_hidden, device=device)

    def forward(
        self,
        lidar: Tensor,
        state: Tensor,
        nodes: Tensor,
        mask: Tensor,
        h: Tensor | None = None,
        *,
        deterministic_mask: bool | None = None,
        gumbel_noise: Tensor | None = None,
    ) -> NetOutput:
        """One step for ``B`` agents.

        Args:
            lidar: ``[B, n_rays]`` ranges (m).
            state: ``[B, STATE_DIM]`` intrinsic state (``hamron.sim.observation.STATE_FIELDS``).
            nodes: ``[B, N, F]`` node features, node 0 the ego; ``mask [B, N]`` bool visibility.
            h: ``[B, H]`` previous GRU state (zeros if None).
            deterministic_mask: argmax keep mask (True) or hard Gumbel sample (False);
                None follows the module mode (``eval()`` -> deterministic).
            gumbel_noise: ``[B, N, 2]`` noise to use instead of sampling (stochastic mode only).
        """
        det = self._mode(deterministic_mask)
        mask = mask.bool()
        if h is None:
            h = self.initial_state(lidar.shape[0], lidar.device)
        joint, attention, keep, keep_prob, noise = self._encode(lidar, state, nodes, mask, det, gumbel_noise)
        h_new = self.gru.step(self.gru.input_proj(joint), h)
        mean, log_std, value = self._heads(h_new, state)
        return NetOutput(mean, log_std, value, h_new, attention, keep, keep_prob, noise)

    def forward_sequence(
        self,
        lidar: Tensor,
        state: Tensor,
        nodes: Tensor,
        mask: Tensor,
        h0: Tensor,
        starts: Tensor,
        *,
        deterministic_mask: bool | None = None,
        gumbel_noise: Tensor | None = None,
    ) -> NetOutput:
        """Unroll over ``T`` steps (the PPO update).

        All inputs carry a leading ``[T, B]`` (``lidar [T, B, n_rays]``, ``nodes [T, B, N, F]``,
        ``gumbel_noise [T, B, N, 2]`` ...); ``h0 [B, H]`` is the hidden state before step 0 and
        ``starts [T, B]`` bool marks agents reset just before step t (their hidden state is
        zeroed first). The encoders run once over the T*B samples; only the GRU is sequential.
        Outputs are ``[T, B, ...]``; ``h_new`` is the state after the last step.
        """
        det = self._mode(deterministic_mask)
        T, B = lidar.shape[:2]
        mask, starts = mask.bool(), starts.bool()
        flat = lambda a: None if a is None else a.reshape(T * B, *a.shape[2:])  # noqa: E731
        joint, attention, keep, keep_prob, noise = self._encode(
            flat(lidar), flat(state), flat(nodes), flat(mask), det, flat(gumbel_noise)
        )
        gi = self.gru.input_proj(joint).view(T, B, -1)  # [T, B, 3H], one matmul
        hseq, h = self.gru.unroll(gi, h0, starts)  # [T, B, H], [B, H]
        mean, log_std, value = self._heads(hseq, state)
        unflat = lambda a: None if a is None else a.view(T, B, *a.shape[1:])  # noqa: E731
        return NetOutput(mean, log_std, value, h, unflat(attention), unflat(keep), unflat(keep_prob), unflat(noise))
