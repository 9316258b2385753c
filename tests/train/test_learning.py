"""A learning test: one robot, no humans, no obstacles, must learn to reach its goal, with every
policy architecture (HAMRON and the Table I baselines)."""

import pytest

from hamron.evaluate import evaluate
from hamron.policy.learned import LearnedPolicy
from hamron.policy.networks import ARCHITECTURES
from hamron.sim.scenario import Scenario
from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer

BUDGET = 150_000  # robot-steps: about two minutes on a 2-core CI machine


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_single_robot_learns_to_reach_its_goal(arch, tmp_path):
    sc = Scenario.model_validate({"name": "empty", "robots": {"count": 1}})
    cfg = TrainConfig(
        arch=arch, total_steps=BUDGET, num_envs=16, rollout_steps=64, chunk_len=16, num_minibatches=4, update_epochs=3,
        learning_rate=1e-3, seed=0, checkpoint_every=10_000, eval_every=10_000,
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run", scenario=sc)
    trainer.train(progress=False)
    log = evaluate(LearnedPolicy(sc.sim, trainer.net), sc, episodes=50, seed=0)
    m = log.summary()
    assert m["success"].mean >= 0.9, {k: str(v) for k, v in m.items()}
