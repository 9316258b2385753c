"""``--device cuda``: the network, the rollout's inference and the update on the GPU, the
simulator on the CPU. Runs only where a CUDA device exists (the issue asks for exactly that)."""

from __future__ import annotations

import pytest
import torch

from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, load_checkpoint_policy, read_checkpoint
from hamron.train.ppo import Trainer
from tests.train.test_ppo import tiny_config, tiny_scenario

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.mark.parametrize("workers", [1, 2])
def test_training_on_cuda(tmp_path, workers):
    cfg = tiny_config(device="cuda", num_envs=4, workers=workers, total_steps=4 * 16 * 4 * 2)
    with Trainer(cfg, tmp_path / "run", scenario=tiny_scenario()) as tr:
        before = {k: v.clone() for k, v in tr.net.state_dict().items()}
        assert next(tr.net.parameters()).is_cuda
        last = tr.train(progress=False)
    assert tr.update == 4
    assert all(torch.isfinite(torch.tensor(v)) for k, v in last.items() if k.startswith("losses/"))
    assert any(not torch.equal(before[k], v) for k, v in tr.net.state_dict().items())  # it learned something
    # The checkpoint loads on the CPU and resumes on the GPU.
    policy = load_checkpoint_policy(tmp_path / "run" / POLICY_FILE, tr.scenario.sim)
    assert policy is not None
    assert read_checkpoint(tmp_path / "run" / TRAINING_FILE)["progress"]["update"] == 4
    with Trainer.from_checkpoint(tmp_path / "run", changes={"total_steps": 5 * 16 * 4 * 2}) as resumed:
        resumed.train(progress=False)
    assert resumed.update == 5
