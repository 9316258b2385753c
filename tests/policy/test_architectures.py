"""The Table I baselines (LiDAR-Nav, HEIGHT) beside HAMRON: the shared network interface,
masking and order where a network reads the detected nodes, LiDAR-Nav's scan stack, and the
checkpoint round trip through the trainer for every architecture."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hamron.policy.checkpoint import POLICY_FILE, read_checkpoint
from hamron.policy.height import HeightConfig, HeightNet
from hamron.policy.learned import LearnedPolicy
from hamron.policy.lidar_nav import LidarNavConfig, LidarNavNet
from hamron.policy.networks import ARCHITECTURES, architecture_of, build_network, network_config
from hamron.policy.registry import load_policy
from hamron.sim.config import SimConfig
from hamron.sim.scenario import Scenario
from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer
from tests.policy.test_hamron_net import make_inputs, make_observation

torch.set_num_threads(1)
ATOL = 1e-5


def make(arch: str, seed: int = 0):
    torch.manual_seed(seed)
    net = build_network(network_config(arch, SimConfig()))
    with torch.no_grad():  # outputs that react visibly to the inputs
        for p in net.parameters():
            if p.dim() == 2 and p.shape[0] <= 2:
                p.normal_(0.0, 0.5)
    return net.eval()


def close(a, b, atol=ATOL):
    for name in ("mean", "value", "h_new"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), atol=atol, rtol=1e-4)


# ---- the interface, every architecture ----------------------------------------------------


@pytest.mark.parametrize("arch", ARCHITECTURES)
@pytest.mark.parametrize("N", [1, 6])
def test_shapes_and_what_the_sandbox_draws(arch, N):
    net = make(arch)
    assert architecture_of(net.cfg) == arch
    B = 5
    lidar, state, nodes, mask = make_inputs((B,), N)
    out = net(lidar, state, nodes, mask)
    H = net.initial_state(B).shape[1]
    assert out.mean.shape == out.log_std.shape == (B, 2) and out.value.shape == (B,) and out.h_new.shape == (B, H)
    assert all(torch.isfinite(t).all() for t in out if t is not None)
    if arch == "lidar_nav":
        assert out.attention is None and out.keep is None  # it sees no nodes
    else:
        assert out.attention.shape == out.keep.shape == (B, N)
        others = out.keep[:, 1:]
        assert (others[~mask[:, 1:]] == 0).all()  # nothing undetected is drawn as attended


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_forward_sequence_equals_stepping_with_resets(arch):
    net = make(arch)
    T, B, N = 7, 4, 6
    lidar, state, nodes, mask = make_inputs((T, B), N, seed=2)
    g = torch.Generator().manual_seed(1)
    starts = torch.rand(T, B, generator=g) < 0.3
    h0 = net.initial_state(B)
    # A state that has run a few steps already (HAMRON's and HEIGHT's GRU, LiDAR-Nav's scans).
    for t in range(3):
        h0 = net(lidar[t] * 0.5, state[t], nodes[t], mask[t], h0, deterministic_mask=True).h_new
    seq = net.forward_sequence(lidar, state, nodes, mask, h0, starts, deterministic_mask=True)
    h = h0
    for t in range(T):
        h = torch.where(starts[t].unsqueeze(-1), 0.0, h)
        step = net(lidar[t], state[t], nodes[t], mask[t], h, deterministic_mask=True)
        h = step.h_new
        torch.testing.assert_close(seq.mean[t], step.mean, atol=ATOL, rtol=1e-4)
        torch.testing.assert_close(seq.value[t], step.value, atol=ATOL, rtol=1e-4)
    torch.testing.assert_close(seq.h_new, h, atol=ATOL, rtol=1e-4)


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_bf16_autocast_is_close_to_float32(arch):
    net = make(arch)
    seq = make_inputs((4, 3), 6)
    starts = torch.zeros(4, 3, dtype=torch.bool)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net.forward_sequence(*seq, net.initial_state(3), starts)
    ref = net.forward_sequence(*seq, net.initial_state(3), starts)
    assert torch.isfinite(out.mean).all() and (out.mean.float() - ref.mean).abs().max() < 0.1


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_gradients_reach_every_parameter(arch):
    net = make(arch).train()
    seq = make_inputs((3, 4), 6)
    out = net.forward_sequence(
        *seq, net.initial_state(4), torch.zeros(3, 4, dtype=torch.bool), deterministic_mask=False
    )
    (out.mean.square().sum() + out.value.sum() + out.log_std.sum()).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing


# ---- HEIGHT: a set input ------------------------------------------------------------------


def test_height_ignores_undetected_nodes_and_padding():
    net = make("height")
    B, N = 6, 8
    lidar, state, nodes, mask = make_inputs((B,), N)
    ref = net(lidar, state, nodes, mask)
    junk = torch.where(mask.unsqueeze(-1), nodes, torch.full_like(nodes, float("nan")))  # NaN where unseen
    close(net(lidar, state, junk, mask), ref)
    pad_nodes = torch.cat([nodes, torch.randn(B, 3, nodes.shape[-1])], 1)
    pad_mask = torch.cat([mask, torch.zeros(B, 3, dtype=torch.bool)], 1)
    padded = net(lidar, state, pad_nodes, pad_mask)
    close(padded, ref)
    torch.testing.assert_close(padded.attention[:, :N], ref.attention)


@pytest.mark.parametrize("perm_seed", range(3))
def test_height_does_not_depend_on_the_order_of_the_others(perm_seed):
    net = make("height")
    B, N = 5, 9
    lidar, state, nodes, mask = make_inputs((B,), N, seed=perm_seed)
    perm = torch.cat(
        [
            torch.zeros(1, dtype=torch.long),
            1 + torch.randperm(N - 1, generator=torch.Generator().manual_seed(perm_seed)),
        ]
    )
    ref = net(lidar, state, nodes, mask)
    out = net(lidar, state, nodes[:, perm], mask[:, perm])
    close(out, ref)
    torch.testing.assert_close(out.attention, ref.attention[:, perm], atol=1e-6, rtol=1e-5)


def test_height_sees_the_detected_crowd_and_nothing_when_nothing_is_detected():
    net = make("height")
    B, N = 4, 6
    lidar, state, nodes, mask = make_inputs((B,), N, p_visible=1.0)
    moved = nodes.clone()
    moved[:, 1:, 4:] += 1.0  # every other node a metre away from where it was
    assert not torch.allclose(net(lidar, state, moved, mask).mean, net(lidar, state, nodes, mask).mean)
    none = mask.clone()
    none[:, 1:] = False
    out = net(lidar, state, nodes, none)
    assert torch.isfinite(out.mean).all() and (out.attention == 0).all() and (out.keep[:, 1:] == 0).all()
    assert torch.allclose(out.attention[:, 1:].sum(-1), torch.zeros(B))
    full = net(lidar, state, nodes, mask).attention[:, 1:].sum(-1)
    torch.testing.assert_close(full, torch.ones(B))  # robot-human attention: a distribution over the detected


def test_height_treats_robots_as_humans():
    """No robot node type: a detected robot and a human at the same place and speed are alike."""
    net = make("height")
    lidar, state, nodes, mask = make_inputs((3,), 5, p_visible=1.0)
    as_robot, as_human = nodes.clone(), nodes.clone()
    as_robot[:, 1:, 1:3] = torch.tensor([1.0, 0.0])  # is_robot
    as_human[:, 1:, 1:3] = torch.tensor([0.0, 1.0])  # is_human
    close(net(lidar, state, as_robot, mask), net(lidar, state, as_human, mask))


def test_height_config_refuses_heads_that_do_not_divide():
    with pytest.raises(ValueError, match="self_attn_heads"):
        HeightNet(HeightConfig(self_attn=128, self_attn_heads=3))


# ---- LiDAR-Nav: three scans, nothing else -------------------------------------------------


def test_lidar_nav_sees_the_last_three_scans_and_not_the_fourth():
    net = make("lidar_nav")
    B = 3
    g = torch.Generator().manual_seed(0)
    scans = [torch.rand(B, 230, generator=g) * 6 for _ in range(5)]
    _, state, nodes, mask = make_inputs((B,), 4)

    def after(seq):
        h = None
        for s in seq:
            out = net(s, state, nodes, mask, h)
            h = out.h_new
        return out

    ref = after(scans[:4])  # sees scans 1, 2, 3
    other_first = [scans[4], *scans[1:4]]  # only the 4th-last scan differs
    close(after(other_first), ref)
    other_third = [scans[0], scans[4], *scans[2:4]]  # the 3rd-last scan differs
    assert not torch.allclose(after(other_third).mean, ref.mean)
    # At an episode's start the current scan stands in for the two it has not seen.
    close(net(scans[0], state, nodes, mask), after([scans[0]] * 3), atol=1e-6)


def test_lidar_nav_ignores_the_detected_nodes_and_sees_goal_and_velocity():
    net = make("lidar_nav")
    lidar, state, nodes, mask = make_inputs((4,), 6)
    ref = net(lidar, state, nodes, mask)
    close(net(lidar, state, torch.randn_like(nodes), ~mask), ref)
    moved = state.clone()
    moved[:, 0] += 2.0  # the goal 2 m further ahead
    assert not torch.allclose(net(lidar, moved, nodes, mask).mean, ref.mean)
    assert isinstance(net.cfg, LidarNavConfig) and isinstance(net, LidarNavNet)


# ---- the policy wrapper and checkpoints, every architecture --------------------------------


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_policy_acts_within_the_speed_limit(arch):
    obs = make_observation().flat()
    policy = LearnedPolicy(SimConfig(), make(arch))
    a = policy.act(obs)
    assert a.shape == (len(obs.active), 2) and np.isfinite(a).all()
    assert (np.linalg.norm(a, axis=-1) <= obs.state[:, -1] + 1e-9).all() and (a[~obs.active] == 0).all()
    assert policy.last_value.shape == (len(obs.active),)
    assert (policy.last_attention is None) == (arch == "lidar_nav")


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_trained_checkpoint_round_trip_and_resume(arch, tmp_path):
    sc = Scenario.model_validate({"name": "tiny", "robots": {"count": 2}, "humans": {"count": 3}})
    cfg = TrainConfig(
        arch=arch,
        total_steps=4 * 2 * 8 * 3,
        num_envs=4,
        rollout_steps=8,
        chunk_len=4,
        num_minibatches=2,
        checkpoint_every=2,
        eval_every=1000,
    )
    run = tmp_path / "run"
    with Trainer(cfg, run, scenario=sc) as tr:
        tr.train(progress=False, stop_after=2)
        weights = {k: v.clone() for k, v in tr.net.state_dict().items()}
    data = read_checkpoint(run / POLICY_FILE)
    assert data["arch"] == arch
    policy = load_policy(str(run), sc.sim)
    assert isinstance(policy, LearnedPolicy) and policy.name.startswith(f"{arch}:")
    for k, v in policy.net.state_dict().items():
        torch.testing.assert_close(v, weights[k])
    with Trainer.from_checkpoint(run) as resumed:
        assert architecture_of(resumed.net_config) == arch and resumed.update == 2
        resumed.train(progress=False)
        assert resumed.update == resumed.num_updates == 3


def test_a_network_config_of_another_architecture_is_refused(tmp_path):
    sc = Scenario.model_validate({"name": "tiny", "robots": {"count": 1}})
    with pytest.raises(ValueError, match="arch: the run trains 'height'"):
        Trainer(
            TrainConfig(arch="height", num_envs=2),
            tmp_path / "r",
            scenario=sc,
            net_config=network_config("hamron", sc.sim),
        )


def test_unknown_arch_is_refused_by_name():
    from pydantic import ValidationError

    with pytest.raises(ValidationError) as err:
        TrainConfig(arch="resnet")
    assert err.value.errors()[0]["loc"] == ("arch",)
