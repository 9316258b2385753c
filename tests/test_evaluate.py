"""The evaluation harness (hamron/evaluate.py): its step watcher."""

from __future__ import annotations

import numpy as np

from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.scenario import load_scenario
from hamron.sim.state import RUNNING, SUCCESS


def test_a_watcher_sees_every_step_of_every_episode_and_changes_nothing():
    sc = load_scenario("open_crossing").with_robots(2)
    policy = load_policy("straight", sc.sim)
    seen = {"ended": 0, "succeeded": 0}

    def watch(before, after, actions, info, running):
        assert actions.shape == (len(running), 2, 2)
        going = running & ~info["env_done"]  # (an episode that ended starts again at t = 0)
        np.testing.assert_array_equal(after.t[going], before.t[going] + 1)
        ended = (info["outcome"] != RUNNING) & running[:, None]
        seen["ended"] += int(ended.sum())
        seen["succeeded"] += int(((info["outcome"] == SUCCESS) & running[:, None]).sum())

    watched = evaluate(policy, sc, episodes=5, seed=2, batch=3, watch=watch)
    plain = evaluate(policy, sc, episodes=5, seed=2, batch=3)
    assert watched.summary() == plain.summary()
    assert seen["ended"] == len(plain) == 10  # every robot-episode ends once, in a step the watcher saw
    assert seen["succeeded"] == round(plain.summary()["success"].mean * len(plain))
