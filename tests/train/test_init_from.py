"""TrainConfig.init_from: a run that starts from a trained checkpoint's network."""

from __future__ import annotations

import pytest
import torch

from hamron.policy.checkpoint import POLICY_FILE
from hamron.train.ppo import Trainer
from tests.helpers import save_network_checkpoint
from tests.train.test_ppo import tiny_config, tiny_scenario


def test_a_run_starts_from_the_checkpoint_s_weights_and_trains_on(tmp_path):
    first = Trainer(tiny_config(total_steps=16 * 2 * 2), tmp_path / "first", scenario=tiny_scenario())
    first.train(progress=False)
    tuned = Trainer(tiny_config(total_steps=16 * 2 * 2, init_from=str(tmp_path / "first" / POLICY_FILE), seed=9), tmp_path / "tuned", scenario=tiny_scenario())
    for (k, a), (_, b) in zip(first.net.state_dict().items(), tuned.net.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    fresh = Trainer(tiny_config(total_steps=16 * 2 * 2, seed=9), tmp_path / "fresh", scenario=tiny_scenario())
    assert not all(torch.equal(a, b) for a, b in zip(first.net.state_dict().values(), fresh.net.state_dict().values(), strict=True))
    tuned.train(progress=False)
    assert not all(torch.equal(a, b) for a, b in zip(first.net.state_dict().values(), tuned.net.state_dict().values(), strict=True))
    resumed = Trainer.from_checkpoint(tmp_path / "tuned")  # resumes its own weights, not the start's
    for (k, a), (_, b) in zip(tuned.net.state_dict().items(), resumed.net.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def test_a_checkpoint_of_another_architecture_is_refused(tmp_path):
    save_network_checkpoint(tmp_path / "lidar", "lidar_nav", tiny_scenario())
    with pytest.raises(ValueError, match="arch: the run trains 'hamron', the checkpoint .* holds 'lidar_nav'"):
        Trainer(tiny_config(init_from=str(tmp_path / "lidar")), tmp_path / "run", scenario=tiny_scenario())
    with pytest.raises(ValueError, match="no_such_checkpoint"):
        Trainer(tiny_config(init_from="no_such_checkpoint"), tmp_path / "run2", scenario=tiny_scenario())
