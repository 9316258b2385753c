import numpy as np
from pettingzoo.test import parallel_api_test

from hamron.sim.pettingzoo_env import HamronParallelEnv
from hamron.sim.scenario import load_scenario


def test_parallel_api_test_passes():
    parallel_api_test(HamronParallelEnv(load_scenario("paper_default")), num_cycles=300)


def test_agents_leave_when_done_and_rewards_are_per_term():
    env = HamronParallelEnv(load_scenario("open_crossing"))
    obs, infos = env.reset(seed=1)
    assert set(obs) == {"robot_0", "robot_1", "robot_2"}
    assert obs["robot_0"]["lidar"].shape == (230,)
    steps = 0
    while env.agents:
        act = {a: np.array([1.0, 0.0], np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(act)
        for a in rew:
            parts = sum(v for k, v in info[a].items() if k.startswith("reward/"))
            assert np.isclose(rew[a], parts)
        steps += 1
    assert steps <= 100
