"""The training speed levers: truncation bootstraps evaluated once per rollout, and the
``torch.compile`` options of the trainer (inference in the rollout, the update's loss), each
against the eager computation it replaces."""

import numpy as np
import pytest
import torch

from hamron.train.config import ResumeConflict, TrainConfig, resume_config
from hamron.train.ppo import Trainer, make_minibatch_loss, native_bfloat16, resolve_precision
from tests.helpers import make_scenario


def small_config(**kw) -> TrainConfig:
    # Staggered starts and 20-step episodes: several environments are truncated within 16 steps.
    base = dict(
        num_envs=4,
        rollout_steps=16,
        chunk_len=4,
        num_minibatches=2,
        update_epochs=1,
        total_steps=10**6,
        seed=5,
        eval_every=1000,
    )
    return TrainConfig(**(base | kw))


def small_scenario():
    return make_scenario(
        robots=[((-4.0, -4.0), (4.0, 4.0)), ((4.0, -4.0), (-4.0, 4.0))],
        humans=[((-5.0, 0.0), (5.0, 0.0))],
        obstacles=[(0.0, 0.0, 0.5)],
        max_steps=20,
    )


class NoBootstrap(Trainer):
    """Keeps the truncated agents' final observations but adds no value to their rewards."""

    def _add_final_values(self, rewards, finals):
        self.finals = finals


def test_bootstraps_batched_once_per_rollout_equal_per_step_values(tmp_path):
    cfg = small_config()
    batched = Trainer(cfg, tmp_path / "a", scenario=small_scenario())
    plain = NoBootstrap(cfg, tmp_path / "b", scenario=small_scenario())
    rb, rp = batched.collect(), plain.collect()
    for name in ("lidar", "nodes", "mask", "actions", "logprobs", "values", "dones", "valid", "starts"):
        assert torch.equal(getattr(rb.buffers, name), getattr(rp.buffers, name)), name
    # Expected: gamma * V(final observation) of each truncated agent, evaluated step by step
    # with its pre-reset hidden state, as before batching; nothing anywhere else.
    expected = torch.zeros_like(rp.buffers.rewards)
    assert plain.finals, "no agent was truncated: the test would check nothing"
    with torch.no_grad():
        for steps, agents, lidar, state, nodes, mask, h in plain.finals:
            expected[steps, agents] = cfg.gamma * plain.net(lidar, state, nodes, mask, h, deterministic_mask=True).value
    added = rb.buffers.rewards - rp.buffers.rewards
    assert (expected != 0).sum() >= 2
    torch.testing.assert_close(
        added, expected, rtol=0, atol=1e-6
    )  # measured: 2.4e-7 (float32 rounding of another batch size)


def test_compiled_inference_acts_as_the_eager_network(tmp_path):
    cfg = small_config()
    eager = Trainer(cfg, tmp_path / "a", scenario=small_scenario())
    compiled = Trainer(cfg.model_copy(update={"compile": "inference"}), tmp_path / "b", scenario=small_scenario())
    re, rc = eager.collect(), compiled.collect()
    # Step 0 sees the same observation and noise; later steps may drift apart with the last bits.
    for name in ("values", "logprobs", "actions"):
        torch.testing.assert_close(
            getattr(rc.buffers, name)[0], getattr(re.buffers, name)[0], rtol=0, atol=1e-5
        )  # measured: equal here; 3e-7 on 192 random agents
    assert not torch.equal(rc.buffers.actions[0], torch.zeros_like(rc.buffers.actions[0]))


def minibatch(trainer: Trainer, L: int):
    """The first L steps of one rollout as an update minibatch, with made-up advantages and returns."""
    ro = trainer.collect()
    d = {
        name: getattr(ro.buffers, name)[:L]
        for name in ("lidar", "state", "nodes", "mask", "starts", "noise", "actions", "logprobs", "values", "valid")
    }
    g = torch.Generator().manual_seed(0)
    d["adv"], d["ret"] = torch.randn(d["values"].shape, generator=g), torch.randn(d["values"].shape, generator=g)
    return d, ro.chunk_h[0]


def loss_and_grads(net, loss_fn, d, h0):
    net.zero_grad(set_to_none=True)
    loss, stats = loss_fn(net, d, h0)
    loss.backward()
    return loss.detach(), stats, [p.grad.clone() for p in net.parameters()]


@pytest.mark.parametrize(("precision", "tol"), [("float32", 1e-5), ("bfloat16", 3e-2)])
def test_compiled_update_loss_and_gradients_match_eager(tmp_path, precision, tol):
    cfg = small_config(precision=precision)
    trainer = Trainer(cfg, tmp_path / "a", scenario=small_scenario())
    trainer.net.train()
    d, h0 = minibatch(trainer, cfg.chunk_len)
    loss_fn = make_minibatch_loss(cfg, torch.device("cpu"))
    le, se, ge = loss_and_grads(trainer.net, loss_fn, d, h0)
    lc, sc, gc = loss_and_grads(trainer.net, torch.compile(loss_fn, dynamic=False), d, h0)
    # Measured on this test's data: float32 loss 7e-8 relative, gradients 1.3e-7 of the largest
    # entry; bfloat16 autocast 9e-4 and 7e-3 (the rounding of a differently fused graph).
    torch.testing.assert_close(lc, le, rtol=tol, atol=tol * le.abs().item())
    for k in ("policy_loss", "value_loss", "approx_kl"):
        torch.testing.assert_close(sc[k], se[k], rtol=tol, atol=tol)
    scale = max(g.abs().max().item() for g in ge)
    assert scale > 0
    for a, b in zip(gc, ge, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=tol * scale)


def test_trainer_with_compiled_update_learns_like_the_eager_one(tmp_path):
    cfg = small_config(precision="float32")
    eager = Trainer(cfg, tmp_path / "a", scenario=small_scenario())
    compiled = Trainer(cfg.model_copy(update={"compile": "update"}), tmp_path / "b", scenario=small_scenario())
    ro = eager.collect()
    se, sc = eager.learn(ro), compiled.learn(ro)
    for k in ("losses/policy_loss", "losses/value_loss", "losses/grad_norm"):
        assert np.isfinite(sc[k])
        np.testing.assert_allclose(sc[k], se[k], rtol=1e-3, err_msg=k)  # measured: 1.5e-5 at most


@pytest.mark.parametrize("native", [False, True])
def test_auto_precision_is_bfloat16_only_where_the_cpu_has_it_natively(tmp_path, monkeypatch, native):
    # Both of torch's CPU feature probes report the answer under test.
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.setattr(torch.cpu, probe, lambda: native)
    cpu = torch.device("cpu")
    assert native_bfloat16(cpu) is native
    expected = "bfloat16" if native else "float32"
    assert resolve_precision("auto", cpu) == expected
    for explicit in ("float32", "bfloat16"):
        assert resolve_precision(explicit, cpu) == explicit  # a choice made is kept on any CPU
    auto = Trainer(small_config(), tmp_path / "a", scenario=small_scenario())
    assert auto.cfg.precision == "auto" and auto.precision == expected
    # The update's loss under auto is the resolved precision's, to the bit, and not the other's.
    auto.net.train()
    d, h0 = minibatch(auto, auto.cfg.chunk_len)
    cpu_loss = lambda precision: make_minibatch_loss(small_config(precision=precision), cpu)(auto.net, d, h0)[0]  # noqa: E731
    other = "float32" if native else "bfloat16"
    with torch.no_grad():
        assert torch.equal(cpu_loss("auto"), cpu_loss(expected))
        assert not torch.equal(cpu_loss("auto"), cpu_loss(other))


def test_a_resumed_run_may_change_its_precision():
    saved = small_config(precision="bfloat16")
    assert resume_config(saved, {"precision": "float32"}).precision == "float32"
    with pytest.raises(ResumeConflict, match="learning_rate"):
        resume_config(saved, {"precision": "float32", "learning_rate": 1e-3})
