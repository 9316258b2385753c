"""HamronNet and LearnedPolicy: shapes, masking and padding, permutation invariance, the Gumbel
interaction filter, sequence unrolling, and the numpy Policy wrapper."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hamron.policy.hamron_net import HamronNet, HamronNetConfig, sample_gumbel
from hamron.policy.layers import GRUCore
from hamron.policy.learned import LearnedPolicy
from hamron.sim.config import SimConfig
from hamron.sim.observation import (
    NODE_RADIUS,
    NODE_TRAJ_START,
    STATE_DIM,
    Observation,
    S,
    node_dim,
)

torch.set_num_threads(1)

F_DIM = node_dim(5)
ATOL = 1e-5


def make_net(seed: int = 0, **overrides) -> HamronNet:
    """A small net whose keep/drop logits are spread out, so that both decisions occur."""
    torch.manual_seed(seed)
    cfg = HamronNetConfig(keep_bias_init=0.0, **overrides)
    net = HamronNet(cfg)
    with torch.no_grad():
        net.keep_out.weight.normal_(0.0, 1.0)
        net.actor[-1].weight.normal_(0.0, 0.5)  # outputs that react visibly to the inputs
    return net


def make_inputs(lead: tuple[int, ...], n: int, seed: int = 0, p_visible: float = 0.6):
    """Random inputs with leading shape ``lead``: lidar, state, nodes, mask (node 0 visible)."""
    g = torch.Generator().manual_seed(seed)
    lidar = torch.rand(*lead, 230, generator=g) * 6.0
    state = torch.randn(*lead, STATE_DIM, generator=g)
    state[..., S["pref_speed"]] = 0.5 + torch.rand(lead, generator=g)
    nodes = torch.randn(*lead, n, F_DIM, generator=g) * 2.0
    nodes[..., 0, :] = 0.0
    nodes[..., 0, 0] = 1.0  # is_ego
    nodes[..., 0, NODE_RADIUS] = 0.3
    mask = torch.rand(*lead, n, generator=g) < p_visible
    mask[..., 0] = True
    nodes = nodes * mask.unsqueeze(-1)  # hidden nodes are all zeros, as in the observation
    nodes[..., 0, 0] = 1.0
    return lidar, state, nodes, mask


def outputs_close(a, b, atol=ATOL):
    for name in ("mean", "value", "h_new"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), atol=atol, rtol=1e-4)


# ---- shapes -------------------------------------------------------------------------------


@pytest.mark.parametrize("B", [1, 7])
@pytest.mark.parametrize("N", [1, 5, 33])
@pytest.mark.parametrize("deterministic", [True, False])
def test_output_shapes(B, N, deterministic):
    net = make_net()
    lidar, state, nodes, mask = make_inputs((B,), N)
    out = net(lidar, state, nodes, mask, deterministic_mask=deterministic)
    H = net.cfg.gru_hidden
    assert out.mean.shape == (B, 2) and out.log_std.shape == (B, 2)
    assert out.value.shape == (B,) and out.h_new.shape == (B, H)
    for t in (out.attention, out.keep, out.keep_prob):
        assert t.shape == (B, N)
    assert (out.gumbel_noise is None) == deterministic
    if not deterministic:
        assert out.gumbel_noise.shape == (B, N, 2)
    for t in out:
        if t is not None:
            assert torch.isfinite(t).all()
    torch.testing.assert_close(out.attention.sum(-1), torch.ones(B))

    T = 3
    seq = make_inputs((T, B), N, seed=1)
    starts = torch.zeros(T, B, dtype=torch.bool)
    so = net.forward_sequence(*seq, net.initial_state(B), starts, deterministic_mask=deterministic)
    assert so.mean.shape == (T, B, 2) and so.value.shape == (T, B) and so.h_new.shape == (B, H)
    assert so.attention.shape == so.keep.shape == so.keep_prob.shape == (T, B, N)


def test_config_from_sim_and_size():
    cfg = HamronNetConfig.from_sim(SimConfig())
    assert cfg.num_rays == 230 and cfg.node_dim == F_DIM and cfg.lidar_max_range == 6.0
    n = HamronNet(cfg).num_parameters()
    assert 100_000 <= n <= 300_000, n
    with pytest.raises(ValueError):
        HamronNetConfig(no_such_field=1)


def test_inactive_agent_all_masked_is_finite():
    net = make_net()
    lidar, state, nodes, mask = make_inputs((3,), 5)
    mask[1] = False  # an agent out of the world: not even node 0 visible
    nodes[1] = 0.0
    out = net(lidar, state, nodes, mask, deterministic_mask=False)
    assert all(torch.isfinite(t).all() for t in out if t is not None)


def test_bf16_autocast_runs():
    net = make_net()
    seq = make_inputs((4, 3), 6)
    net.eval()
    starts = torch.zeros(4, 3, dtype=torch.bool)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net.forward_sequence(*seq, net.initial_state(3), starts)
    assert torch.isfinite(out.mean).all() and torch.isfinite(out.value).all()
    ref = net.forward_sequence(*seq, net.initial_state(3), starts)
    assert (out.mean.float() - ref.mean).abs().max() < 0.1


# ---- masking, padding, order --------------------------------------------------------------


@pytest.mark.parametrize("deterministic", [True, False])
def test_masked_nodes_have_no_influence(deterministic):
    net = make_net()
    B, N = 6, 9
    lidar, state, nodes, mask = make_inputs((B,), N)
    noise = sample_gumbel((B, N, 2), torch.Generator().manual_seed(3))
    out = net(lidar, state, nodes, mask, deterministic_mask=deterministic, gumbel_noise=noise)

    junk = 100.0 * torch.randn(B, N, F_DIM)
    junk[torch.rand(B, N, F_DIM) < 0.2] = torch.nan  # even NaN in a hidden node is harmless
    nodes2 = torch.where(mask.unsqueeze(-1), nodes, junk)
    noise2 = torch.where(mask.unsqueeze(-1), noise, torch.randn(B, N, 2))
    out2 = net(lidar, state, nodes2, mask, deterministic_mask=deterministic, gumbel_noise=noise2)
    outputs_close(out, out2)
    for name in ("attention", "keep", "keep_prob"):
        torch.testing.assert_close(getattr(out, name), getattr(out2, name), atol=ATOL, rtol=1e-4)
    assert (out.keep[~mask] == 0).all() and (out.attention[~mask] == 0).all()


@pytest.mark.parametrize("deterministic", [True, False])
def test_extra_padded_nodes_change_nothing(deterministic):
    net = make_net()
    B, N, extra = 5, 6, 7
    lidar, state, nodes, mask = make_inputs((B,), N)
    noise = sample_gumbel((B, N, 2), torch.Generator().manual_seed(4))
    out = net(lidar, state, nodes, mask, deterministic_mask=deterministic, gumbel_noise=noise)

    pad_nodes = torch.cat([nodes, torch.randn(B, extra, F_DIM)], 1)
    pad_mask = torch.cat([mask, torch.zeros(B, extra, dtype=torch.bool)], 1)
    pad_noise = torch.cat([noise, torch.randn(B, extra, 2)], 1)
    out2 = net(lidar, state, pad_nodes, pad_mask, deterministic_mask=deterministic, gumbel_noise=pad_noise)
    outputs_close(out, out2)
    torch.testing.assert_close(out2.attention[:, :N], out.attention, atol=ATOL, rtol=1e-4)
    assert torch.equal(out2.keep[:, :N], out.keep)
    assert (out2.keep[:, N:] == 0).all() and (out2.attention[:, N:] == 0).all()


@settings(max_examples=20, deadline=None)
@given(perm_seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12), deterministic=st.booleans())
def test_permuting_other_nodes_changes_nothing(perm_seed, n, deterministic):
    net = make_net()
    B = 4
    lidar, state, nodes, mask = make_inputs((B,), n, seed=perm_seed % 1000)
    noise = sample_gumbel((B, n, 2), torch.Generator().manual_seed(perm_seed))
    perm = torch.cat(
        [
            torch.zeros(1, dtype=torch.long),
            1 + torch.randperm(n - 1, generator=torch.Generator().manual_seed(perm_seed)),
        ]
    )
    net.train(not deterministic)
    out = net(lidar, state, nodes, mask, gumbel_noise=noise)
    out2 = net(lidar, state, nodes[:, perm], mask[:, perm], gumbel_noise=noise[:, perm])
    outputs_close(out, out2)
    torch.testing.assert_close(out2.attention, out.attention[:, perm], atol=ATOL, rtol=1e-4)
    assert torch.equal(out2.keep, out.keep[:, perm])


def test_padded_batch_equals_compact_per_agent_reference():
    """The slow, obvious reference: each agent alone, with only its visible nodes, in a
    shuffled order, gives the same ego outputs as the padded batch."""
    net = make_net().eval()
    B, N = 6, 10
    lidar, state, nodes, mask = make_inputs((B,), N, seed=5)
    out = net(lidar, state, nodes, mask)
    g = torch.Generator().manual_seed(0)
    for b in range(B):
        idx = mask[b].nonzero().squeeze(1)
        idx = torch.cat([idx[:1], idx[1:][torch.randperm(len(idx) - 1, generator=g)]])
        ref = net(lidar[b : b + 1], state[b : b + 1], nodes[b : b + 1, idx], mask[b : b + 1, idx])
        torch.testing.assert_close(ref.mean[0], out.mean[b], atol=ATOL, rtol=1e-4)
        torch.testing.assert_close(ref.value[0], out.value[b], atol=ATOL, rtol=1e-4)
        assert torch.equal(ref.keep[0], out.keep[b, idx])


# ---- the Gumbel interaction filter --------------------------------------------------------


def test_gumbel_mask_hard_ego_kept_invisible_dropped_and_differentiable():
    net = make_net().train()
    B, N = 16, 8
    lidar, state, nodes, mask = make_inputs((B,), N, p_visible=0.7)
    out = net(lidar, state, nodes, mask)  # training mode: stochastic
    assert out.gumbel_noise is not None
    assert torch.isin(out.keep, torch.tensor([0.0, 1.0])).all()
    assert (out.keep[:, 0] == 1).all() and (out.keep_prob[:, 0] == 1).all()
    assert (out.keep[~mask] == 0).all() and (out.keep_prob[~mask] == 0).all()
    others = out.keep[:, 1:][mask[:, 1:]]
    assert 0 < others.sum() < others.numel()  # both decisions taken

    loss = out.mean.square().sum() + out.value.sum()
    loss.backward()
    for p in (net.keep_out.weight, net.keep_j.weight, net.keep_ego.weight):
        assert p.grad is not None and p.grad.abs().sum() > 0


def test_keep_mask_changes_the_output():
    """Dropping edges does something: all-kept and all-dropped graphs differ."""
    net = make_net()
    lidar, state, nodes, mask = make_inputs((5,), 7, p_visible=1.0)
    keep_all = torch.zeros(5, 7, 2)
    keep_all[..., 0] = 1e3
    drop_all = keep_all.flip(-1)
    a = net(lidar, state, nodes, mask, deterministic_mask=False, gumbel_noise=keep_all)
    b = net(lidar, state, nodes, mask, deterministic_mask=False, gumbel_noise=drop_all)
    assert (a.keep == 1).all() and (b.keep[:, 1:] == 0).all()
    assert (a.mean - b.mean).abs().max() > 1e-4


def test_deterministic_mask_is_argmax_and_equals_zero_noise():
    net = make_net()
    lidar, state, nodes, mask = make_inputs((8,), 9)
    det = net(lidar, state, nodes, mask, deterministic_mask=True)
    zero = net(lidar, state, nodes, mask, deterministic_mask=False, gumbel_noise=torch.zeros(8, 9, 2))
    assert torch.equal(det.keep, zero.keep)
    expect = ((det.keep_prob >= 0.5) & mask).float()
    expect[:, 0] = 1
    assert torch.equal(det.keep, expect)
    net.eval()
    assert net(lidar, state, nodes, mask).gumbel_noise is None  # eval() -> deterministic
    net.train()
    assert net(lidar, state, nodes, mask).gumbel_noise is not None


def test_gumbel_keep_frequency_matches_keep_prob():
    net = make_net()
    lidar, state, nodes, mask = make_inputs((1,), 6, p_visible=1.0)
    K = 4000
    rep = lambda t: t.expand(K, *t.shape[1:])  # noqa: E731
    with torch.no_grad():
        out = net(rep(lidar), rep(state), rep(nodes), rep(mask), deterministic_mask=False)
    freq = out.keep.mean(0)
    torch.testing.assert_close(freq, out.keep_prob[0], atol=0.04, rtol=0)


# ---- recurrence ---------------------------------------------------------------------------


def test_gru_core_matches_torch_gru_cell():
    core, cell = GRUCore(10, 6), torch.nn.GRUCell(10, 6)
    with torch.no_grad():
        core.bias_ih.normal_()
        core.bias_hh.normal_()
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(cell, name).copy_(getattr(core, name))
    x, h = torch.randn(5, 10), torch.randn(5, 6)
    torch.testing.assert_close(core.step(core.input_proj(x), h), cell(x, h))


@pytest.mark.parametrize("deterministic", [True, False])
def test_forward_sequence_equals_stepping_with_resets(deterministic):
    net = make_net()
    T, B, N = 6, 5, 7
    lidar, state, nodes, mask = make_inputs((T, B), N, seed=2)
    g = torch.Generator().manual_seed(1)
    starts = torch.rand(T, B, generator=g) < 0.3
    starts[0, 0] = True
    h0 = torch.randn(B, net.cfg.gru_hidden, generator=g)
    noise = sample_gumbel((T, B, N, 2), g)
    seq = net.forward_sequence(
        lidar, state, nodes, mask, h0, starts, deterministic_mask=deterministic, gumbel_noise=noise
    )
    h = h0
    for t in range(T):
        h = torch.where(starts[t].unsqueeze(-1), 0.0, h)
        step = net(lidar[t], state[t], nodes[t], mask[t], h, deterministic_mask=deterministic, gumbel_noise=noise[t])
        h = step.h_new
        torch.testing.assert_close(seq.mean[t], step.mean, atol=ATOL, rtol=1e-4)
        torch.testing.assert_close(seq.value[t], step.value, atol=ATOL, rtol=1e-4)
        assert torch.equal(seq.keep[t], step.keep)
        torch.testing.assert_close(seq.attention[t], step.attention, atol=ATOL, rtol=1e-4)
    torch.testing.assert_close(seq.h_new, h, atol=ATOL, rtol=1e-4)

    # Gradients flow through the whole unroll into h0 (until each agent's first reset).
    h0r = h0.clone().requires_grad_(True)
    net.forward_sequence(lidar, state, nodes, mask, h0r, starts, gumbel_noise=noise).value.sum().backward()
    first_reset = starts.float().argmax(0).masked_fill(~starts.any(0), T)
    assert (h0r.grad[first_reset == 0] == 0).all() and (h0r.grad[first_reset > 0] != 0).any()


def test_mean_respects_pref_speed_box_and_log_prob():
    net = make_net()
    lidar, state, nodes, mask = make_inputs((20,), 5)
    with torch.no_grad():
        net.actor[-1].weight.mul_(100)  # saturate tanh
    out = net(lidar, state, nodes, mask)
    assert (out.mean.abs() <= state[:, S["pref_speed"], None] + 1e-6).all()
    lp = out.dist().log_prob(out.mean).sum(-1)
    assert lp.shape == (20,) and torch.isfinite(lp).all()


# ---- the Policy wrapper -------------------------------------------------------------------


def make_observation(E: int = 2, R: int = 3, H: int = 4, seed: int = 0) -> Observation:
    """A synthetic observation with batch [E, R] and N = R + H nodes."""
    rng = np.random.default_rng(seed)
    N = R + H
    lidar = rng.uniform(0.2, 6.0, (E, R, 230)).astype(np.float32)
    state = rng.normal(size=(E, R, STATE_DIM)).astype(np.float32)
    state[..., S["pref_speed"]] = rng.uniform(0.3, 1.5, (E, R))
    state[..., S["radius"]] = 0.3
    nodes = np.zeros((E, R, N, F_DIM), np.float32)
    nodes[..., 1:, NODE_TRAJ_START:] = rng.uniform(-6, 6, (E, R, N - 1, F_DIM - NODE_TRAJ_START))
    nodes[..., 0, 0] = 1.0
    nodes[..., 1:R, 1] = 1.0
    nodes[..., R:, 2] = 1.0
    nodes[..., NODE_RADIUS] = 0.3
    mask = rng.uniform(size=(E, R, N)) < 0.7
    mask[..., 0] = True
    active = np.ones((E, R), bool)
    active[1, 2] = False
    mask[1, 2] = False
    nodes[~mask] = 0.0
    return Observation(lidar=lidar, state=state, nodes=nodes, mask=mask, active=active)


def test_policy_act_shapes_clipping_and_diagnostics():
    sim = SimConfig()
    obs = make_observation().flat()
    B, N = obs.mask.shape
    policy = LearnedPolicy(sim, make_net())
    with torch.no_grad():
        policy.net.actor[-1].weight.mul_(50)  # big raw means, so that clipping matters
    a = policy.act(obs)
    assert a.shape == (B, 2) and a.dtype == np.float64 and np.isfinite(a).all()
    speed = np.linalg.norm(a, axis=-1)
    assert (speed <= obs.state[:, S["pref_speed"]] + 1e-9).all()
    assert np.isclose(speed[obs.active], obs.state[obs.active, S["pref_speed"]], rtol=1e-6).any()
    assert (a[~obs.active] == 0).all()
    assert policy.last_attention.shape == policy.last_keep.shape == (B, N)
    assert np.isin(policy.last_keep, [0.0, 1.0]).all()
    assert (policy.last_keep[:, 1:][~obs.mask[:, 1:]] == 0).all() and (policy.last_keep[:, 0] == 1).all()
    assert policy.last_value.shape == (B,)


def test_policy_reset_and_recurrence():
    sim = SimConfig()
    obs = make_observation(seed=1).flat()
    policy = LearnedPolicy(sim, make_net())
    a1 = policy.act(obs)
    assert policy.hidden.abs().sum() > 0
    assert (policy.hidden[~torch.as_tensor(obs.active)] == 0).all()  # inactive slots stay zero
    a2 = policy.act(obs)
    assert not np.allclose(a1, a2)  # the hidden state matters
    done = np.zeros(len(a1), bool)
    done[[0, 3]] = True
    h_before = policy.hidden.clone()
    policy.reset(done)
    assert (policy.hidden[done] == 0).all()
    assert torch.equal(policy.hidden[~done], h_before[~done])
    policy.reset()
    np.testing.assert_allclose(policy.act(obs), a1, atol=1e-6)  # fresh start, same actions


def test_stochastic_policy_is_seeded():
    sim = SimConfig()
    obs = make_observation(seed=2).flat()
    net = make_net()
    a = LearnedPolicy(sim, net, deterministic=False, seed=7).act(obs)
    b = LearnedPolicy(sim, net, deterministic=False, seed=7).act(obs)
    c = LearnedPolicy(sim, net, deterministic=False, seed=8).act(obs)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert (np.linalg.norm(a, axis=-1) <= obs.state[:, S["pref_speed"]] + 1e-9).all()
