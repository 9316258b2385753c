"""IPPO: GAE and the PPO loss against hand computations, checkpoints, exact resume (also from a
converted old checkpoint and with changed run settings), the recording of a run."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from hamron.policy.checkpoint import (
    FORMAT_VERSION,
    POLICY_FILE,
    TRAINING_FILE,
    UNSAFE_FORMAT_VERSION,
    CheckpointError,
    convert_checkpoint,
    load_checkpoint_policy,
    read_checkpoint,
)
from hamron.recording.layout import eval_prefix
from hamron.train.config import ResumeConflict, TrainConfig
from hamron.train.ppo import Trainer, gae, ppo_loss
from tests.helpers import make_scenario


def test_gae_matches_hand_computation():
    gamma, lam = 0.9, 0.8
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.4], [0.3]])
    d = torch.tensor([[0.0], [1.0], [0.0]])  # the episode ends at t = 1
    nv = torch.tensor([0.7])
    # t=2: delta = 2 + 0.9*0.7 - 0.3 = 2.33; A2 = 2.33
    # t=1: done -> delta = 0 - 0.4 = -0.4; A1 = -0.4 (no look-ahead past the end)
    # t=0: delta = 1 + 0.9*0.4 - 0.5 = 0.86; A0 = 0.86 + 0.9*0.8*(-0.4) = 0.572
    adv, ret = gae(r, v, d, nv, gamma, lam)
    np.testing.assert_allclose(adv[:, 0].numpy(), [0.572, -0.4, 2.33], atol=1e-6)
    np.testing.assert_allclose(ret.numpy(), (adv + v).numpy())


# Three samples in the world and one padded (weight 0) whose huge values must count nowhere.
# Ratios exp(new - old) = 1.5, 0.5, 1.1; clip 0.2 -> clipped ratios 1.2, 0.8, 1.1.
NEW_LOGP = torch.log(torch.tensor([1.5, 0.5, 1.1, 3.0]))
OLD_LOGP = torch.zeros(4)
ADV = torch.tensor([1.0, -2.0, 4.0, 100.0])
VALUES = torch.tensor([1.0, 0.0, 2.0, 50.0])
OLD_VALUES = torch.tensor([0.5, 0.5, 2.0, 0.0])
RETURNS = torch.tensor([2.0, 1.0, 2.0, -50.0])
ENTROPY = torch.tensor([0.3, 0.6, 0.9, 100.0])
WEIGHTS = torch.tensor([1.0, 1.0, 1.0, 0.0])
COEFS = dict(clip_coef=0.2, vf_coef=0.5, ent_coef=0.1, norm_adv=False)


def test_ppo_loss_clips_both_sides_and_ignores_padding():
    loss, st = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, VALUES, OLD_VALUES, RETURNS, ENTROPY, WEIGHTS, **COEFS)
    # Policy term max(-A r, -A clip(r)) per sample:
    #   A = 1,  r = 1.5: max(-1.5, -1.2) = -1.2  (good action, ratio above 1 + eps: clipped)
    #   A = -2, r = 0.5: max( 1.0,  1.6) =  1.6  (bad action, ratio below 1 - eps: clipped)
    #   A = 4,  r = 1.1: max(-4.4, -4.4) = -4.4  (inside the clip range)
    # mean over the 3 samples in the world: (-1.2 + 1.6 - 4.4) / 3 = -4/3
    assert st["policy_loss"].item() == pytest.approx(-4 / 3, abs=1e-6)
    # Value term 0.5 * mean (v - ret)^2 = 0.5 * (1 + 1 + 0) / 3 = 1/3
    assert st["value_loss"].item() == pytest.approx(1 / 3, abs=1e-6)
    # Entropy mean (0.3 + 0.6 + 0.9) / 3 = 0.6
    assert st["entropy"].item() == pytest.approx(0.6, abs=1e-6)
    # loss = policy - 0.1 * entropy + 0.5 * value = -4/3 - 0.06 + 1/6 = -1.226667
    assert loss.item() == pytest.approx(-4 / 3 - 0.06 + 1 / 6, abs=1e-6)
    # Clipped ratios: 1.5 and 0.5 left [0.8, 1.2], 1.1 did not: 2 of 3.
    assert st["clipfrac"].item() == pytest.approx(2 / 3, abs=1e-6)
    # approx_kl = mean((r - 1) - log r) = ((0.5 - ln 1.5) + (-0.5 - ln 0.5) + (0.1 - ln 1.1)) / 3
    #           = (0.094535 + 0.193147 + 0.004690) / 3 = 0.097457
    assert st["approx_kl"].item() == pytest.approx(0.097457, abs=1e-6)


def test_decoupled_ppo_loss_clips_around_the_proximal_policy_and_weights_by_it():
    plain = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, VALUES, OLD_VALUES, RETURNS, ENTROPY, WEIGHTS, **COEFS)
    same = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, VALUES, OLD_VALUES, RETURNS, ENTROPY, WEIGHTS, **COEFS, prox_logp=OLD_LOGP)
    assert torch.equal(plain[0], same[0])  # a proximal policy that is the rollout's: the plain objective
    # The proximal policy gave the actions probabilities 1.3, 0.5 and 1 times the rollout's:
    # ratios against it 1.5 / 1.3, 1.0, 1.1 (inside the clip range), weights 1.3, 0.5, 1.
    prox = torch.log(torch.tensor([1.3, 0.5, 1.0, 1.0]))
    loss, st = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, VALUES, OLD_VALUES, RETURNS, ENTROPY, WEIGHTS, **COEFS, prox_logp=prox)
    #   1.3 * max(-1.5 / 1.3, same) = -1.5;  0.5 * max(2.0, 2.0) = 1.0;  1 * max(-4.4, -4.4) = -4.4
    assert st["policy_loss"].item() == pytest.approx((-1.5 + 1.0 - 4.4) / 3, abs=1e-6)
    assert st["clipfrac"].item() == 0.0  # against the rollout's policy two of three would be clipped
    assert st["approx_kl"].item() == pytest.approx(((1.5 / 1.3 - 1 - math.log(1.5 / 1.3)) + 0 + (0.1 - math.log(1.1))) / 3, abs=1e-6)
    assert loss.item() == pytest.approx(st["policy_loss"].item() - 0.06 + 1 / 6, abs=1e-6)


def test_ppo_loss_clipped_value_term():
    loss, st = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, VALUES, OLD_VALUES, RETURNS, ENTROPY, WEIGHTS, **COEFS, clip_vloss=True)
    # v_clip = old + clamp(v - old, -0.2, 0.2) = 0.7, 0.3, 2.0
    # max((v - ret)^2, (v_clip - ret)^2) = max(1, 1.69), max(1, 0.49), max(0, 0) = 1.69, 1, 0
    # 0.5 * (1.69 + 1 + 0) / 3 = 0.448333
    assert st["value_loss"].item() == pytest.approx(0.5 * 2.69 / 3, abs=1e-6)
    assert loss.item() == pytest.approx(-4 / 3 - 0.06 + 0.5 * 0.5 * 2.69 / 3, abs=1e-6)


def test_ppo_loss_normalises_advantages_over_the_weighted_samples():
    new = torch.log(torch.tensor([1.0, 1.5, 1.0]))
    adv = torch.tensor([1.0, 3.0, 100.0])  # the third is padding
    w = torch.tensor([1.0, 1.0, 0.0])
    z = torch.zeros(3)
    _, st = ppo_loss(new, z, adv, z, z, z, z, w, clip_coef=0.2, vf_coef=0.5, ent_coef=0.0, norm_adv=True)
    # mean 2, std sqrt(((1-2)^2 + (3-2)^2) / 2) = 1 -> A = -1, 1 (the padding would move both)
    # -1 at r = 1: max(1, 1) = 1; 1 at r = 1.5: max(-1.5, -1.2) = -1.2; mean (1 - 1.2) / 2 = -0.1
    assert st["policy_loss"].item() == pytest.approx(-0.1, abs=1e-6)
    # With no sample in the world every mean is 0 (the weight sum is clamped to 1), not NaN.
    loss, st = ppo_loss(new, z, adv, z, z, z, z, torch.zeros(3), clip_coef=0.2, vf_coef=0.5, ent_coef=0.0, norm_adv=True)
    assert loss.item() == 0.0 and st["policy_loss"].item() == 0.0


def test_ppo_loss_entropy_is_a_bonus_and_values_move_towards_returns():
    ent = ENTROPY.clone().requires_grad_(True)
    v = VALUES.clone().requires_grad_(True)
    loss, _ = ppo_loss(NEW_LOGP, OLD_LOGP, ADV, v, OLD_VALUES, RETURNS, ent, WEIGHTS, **COEFS)
    loss.backward()
    # d loss / d entropy_i = -ent_coef * w_i / sum(w) = -0.1 / 3 for the samples in the world
    np.testing.assert_allclose(ent.grad.numpy(), [-0.1 / 3] * 3 + [0.0], atol=1e-7)
    # d loss / d v_i = vf_coef * (v_i - ret_i) * w_i / sum(w) = 0.5 * (-1, -1, 0) / 3
    np.testing.assert_allclose(v.grad.numpy(), [-0.5 / 3, -0.5 / 3, 0.0, 0.0], atol=1e-7)


def tiny_config(**kw):
    base = dict(num_envs=2, rollout_steps=16, chunk_len=8, num_minibatches=2, update_epochs=2, total_steps=4 * 16 * 2 * 2, seed=3, checkpoint_every=1, eval_every=1000)
    base.update(kw)
    return TrainConfig(**base)


def tiny_scenario():
    return make_scenario(robots=[((-4.0, -4.0), (4.0, 4.0)), ((4.0, -4.0), (-4.0, 4.0))], humans=[((-5.0, 0.0), (5.0, 0.0))], obstacles=[(0.0, 0.0, 0.5)], max_steps=20)


def test_interrupted_and_resumed_run_equals_uninterrupted(tmp_path):
    a = Trainer(tiny_config(), tmp_path / "a", scenario=tiny_scenario())
    a.train(progress=False)
    b = Trainer(tiny_config(), tmp_path / "b", scenario=tiny_scenario())
    b.train(progress=False, stop_after=2)
    assert b.update == 2 and (tmp_path / "b" / TRAINING_FILE).is_file()
    del b
    c = Trainer.from_checkpoint(tmp_path / "b")
    assert c.update == 2
    c.train(progress=False)
    assert c.update == a.update == 4 and c.global_step == a.global_step
    assert_same_run(a, c)
    assert (tmp_path / "a" / POLICY_FILE).is_file()


def assert_same_run(a: Trainer, c: Trainer) -> None:
    """The same weights and the same environments, bit for bit."""
    for (k, pa), (_, pc) in zip(a.net.state_dict().items(), c.net.state_dict().items(), strict=True):
        assert torch.equal(pa, pc), k
    np.testing.assert_array_equal(a.env.state.robot_pos, c.env.state.robot_pos)
    np.testing.assert_array_equal(a.env.state.human_pos, c.env.state.human_pos)


def old_format_checkpoint(data: dict, path) -> None:
    """Write ``data`` (read back by read_checkpoint: numpy arrays) as hamron's format 1 did: a
    plain torch.save with pickled numpy arrays and format_version 1."""
    torch.save({**data, "format_version": UNSAFE_FORMAT_VERSION}, path)


def test_old_checkpoint_is_refused_then_converts_and_resumes_exactly(tmp_path):
    # Format-1 checkpoints pickled numpy arrays, and the oldest kept the simulator state in
    # carry.env_state and its RNG in rng.env: refused with how to convert; converted, they
    # resume exactly.
    a = Trainer(tiny_config(), tmp_path / "a", scenario=tiny_scenario())
    a.train(progress=False)
    b = Trainer(tiny_config(), tmp_path / "b", scenario=tiny_scenario())
    b.train(progress=False, stop_after=2)
    path = tmp_path / "b" / TRAINING_FILE
    data = read_checkpoint(path)
    env = data.pop("env")
    data["rng"]["env"], data["carry"]["env_state"] = env["rng"], env["state"]
    old_format_checkpoint(data, path)
    with pytest.raises(CheckpointError, match=f"hamron checkpoint convert {path}"):
        Trainer.from_checkpoint(tmp_path / "b")
    assert convert_checkpoint(path) == (path, True)
    assert convert_checkpoint(path) == (path, False)  # already converted: left as it is
    assert torch.load(path, weights_only=True)["format_version"] == FORMAT_VERSION
    c = Trainer.from_checkpoint(tmp_path / "b")
    c.train(progress=False)
    assert c.update == a.update == 4
    assert_same_run(a, c)


def test_resume_applies_run_settings_and_refuses_training_settings(tmp_path):
    a = Trainer(tiny_config(), tmp_path / "a", scenario=tiny_scenario())
    a.train(progress=False)
    b = Trainer(tiny_config(), tmp_path / "b", scenario=tiny_scenario())
    b.train(progress=False, stop_after=2)
    with pytest.raises(ResumeConflict, match="update_epochs: the run was trained with 2, not 3"):
        Trainer.from_checkpoint(tmp_path / "b", changes={"update_epochs": 3})
    # When it saves and records changes nothing it learns; repeated values are accepted.
    c = Trainer.from_checkpoint(tmp_path / "b", changes={"checkpoint_every": 3, "eval_every": 7, "seed": 3, "learning_rate": 0.0008})
    assert (c.cfg.checkpoint_every, c.cfg.eval_every) == (3, 7)
    c.train(progress=False)
    assert_same_run(a, c)
    assert read_checkpoint(tmp_path / "b" / TRAINING_FILE)["train_config"]["checkpoint_every"] == 3


def first_reset_steps(trainer, steps):
    """The step at which each environment first ends its episode."""
    first = np.full(trainer.E, -1)
    for k in range(steps):
        *_, info = trainer.env.step(np.zeros((trainer.E, trainer.R, 2)))
        first[(first < 0) & info["env_done"]] = k + 1
    return first


def test_environments_reset_at_staggered_steps(tmp_path):
    max_steps = tiny_scenario().sim.max_steps
    staggered = Trainer(tiny_config(num_envs=8), tmp_path / "s", scenario=tiny_scenario())
    first = first_reset_steps(staggered, max_steps)
    assert (first >= 1).all() and (first <= max_steps).all()
    assert len(set(first.tolist())) >= 4  # 8 draws from 20 steps: at least 4 distinct (p > 0.999)
    lockstep = Trainer(tiny_config(num_envs=8, stagger_episodes=False), tmp_path / "l", scenario=tiny_scenario())
    assert (first_reset_steps(lockstep, max_steps) == max_steps).all()


def test_checkpoint_holds_config_and_loads_as_a_policy(tmp_path):
    t = Trainer(tiny_config(total_steps=64), tmp_path / "r", scenario=tiny_scenario())
    t.train(progress=False)
    data = read_checkpoint(tmp_path / "r" / POLICY_FILE)
    assert {"net_config", "scenario", "train_config", "model"} <= set(data) and "optimizer" not in data
    policy = load_checkpoint_policy(tmp_path / "r", tiny_scenario().sim)
    from hamron.sim.env import VectorEnv

    env = VectorEnv(tiny_scenario(), 1, seed=0)
    a = policy.act(env.reset().flat())
    assert a.shape == (2, 2) and np.isfinite(a).all()
    assert not list((tmp_path / "r").glob("*.tmp"))


def test_bad_checkpoints_say_why(tmp_path):
    t = Trainer(tiny_config(total_steps=64), tmp_path / "r", scenario=tiny_scenario())
    t.export_policy(tmp_path / "p.pt")
    data = torch.load(tmp_path / "p.pt", weights_only=True)
    data["format_version"] = 99
    torch.save(data, tmp_path / "v.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        read_checkpoint(tmp_path / "v.pt")
    data["format_version"] = FORMAT_VERSION
    data["model"]["actor.0.weight"] = torch.zeros(3, 3)
    torch.save(data, tmp_path / "s.pt")
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint_policy(tmp_path / "s.pt", tiny_scenario().sim)
    other = make_scenario(robots=[((-4.0, -4.0), (4.0, 4.0))], lidar={"num_rays": 90})
    with pytest.raises(CheckpointError, match="90"):
        load_checkpoint_policy(tmp_path / "p.pt", other.sim)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        read_checkpoint(tmp_path / "junk.pt")


def test_recording_holds_the_scalars_the_trainer_computed(tmp_path):
    from hamron.recording.reader import entity_paths, read_scalars
    from hamron.recording.writer import TrainRecorder

    logged = []

    class Spy(TrainRecorder):
        def log_scalars(self, step, scalars):
            logged.append((step, dict(scalars)))
            super().log_scalars(step, scalars)

    rec = Spy(tmp_path / "train.rrd", "rec-test", resume=False)
    t = Trainer(tiny_config(eval_every=2), tmp_path / "r", scenario=tiny_scenario(), recorder=rec)
    t.train(progress=False)
    rec.close()
    back = read_scalars(tmp_path / "train.rrd")
    assert len(logged) == t.update == 4
    for name in ("charts/SPS", "losses/policy_loss", "losses/approx_kl", "losses/grad_norm", "reward/potential", "charts/learning_rate"):
        expect = [(s, v[name]) for s, v in logged]
        got = back[name]
        assert [s for s, _ in got] == [s for s, _ in expect]
        np.testing.assert_allclose([v for _, v in got], [v for _, v in expect], rtol=1e-6)
    # One evaluation episode drawn at every second update's step, and none at the others.
    drawn = {p.split("/")[1] for p in entity_paths(tmp_path / "train.rrd") if p.startswith("eval/")}
    assert drawn == {eval_prefix(step).split("/")[1] for step, _ in logged[1::2]}
    assert f"{eval_prefix(logged[1][0])}/robots" in entity_paths(tmp_path / "train.rrd")


def test_trainer_keeps_the_torch_thread_count_it_was_given(tmp_path):
    # In a fresh process whose torch thread pool already exists (as after any earlier torch
    # work), building a Trainer launches numba's OpenMP layer, which once reset the
    # process-wide thread count behind torch's back: a 1-thread run then used 2 threads.
    code = (
        "import sys, torch\n"
        "torch.relu(torch.rand(512, 512))\n"
        "from hamron.train.config import TrainConfig\n"
        "from hamron.train.ppo import Trainer\n"
        "Trainer(TrainConfig(num_envs=1, rollout_steps=4, chunk_len=2, threads=1), sys.argv[1])\n"
        "print(torch.get_num_threads())\n"
    )
    env = dict(os.environ, NUMBA_NUM_THREADS="2")
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run")], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "1"
