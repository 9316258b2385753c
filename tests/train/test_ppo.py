"""IPPO: GAE against a hand computation, checkpoints, exact resume, a learning test."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from hamron.policy.checkpoint import (
    POLICY_FILE,
    TRAINING_FILE,
    CheckpointError,
    load_checkpoint_policy,
    read_checkpoint,
)
from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer, gae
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
    for (k, pa), (_, pc) in zip(a.net.state_dict().items(), c.net.state_dict().items(), strict=True):
        assert torch.equal(pa, pc), k
    np.testing.assert_array_equal(a.env.state.robot_pos, c.env.state.robot_pos)
    assert (tmp_path / "a" / POLICY_FILE).is_file()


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
    data = torch.load(tmp_path / "p.pt", weights_only=False)
    data["format_version"] = 99
    torch.save(data, tmp_path / "v.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        read_checkpoint(tmp_path / "v.pt")
    data["format_version"] = 1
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
    from hamron.train.recorder import TrainRecorder, entity_paths, read_scalars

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
    paths = entity_paths(tmp_path / "train.rrd")
    assert any(p.startswith("/eval/step_") or p.startswith("eval/step_") for p in paths)  # world frames drawn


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
