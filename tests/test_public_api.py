"""The names a user imports from the top of the package, and PettingZoo's constructor."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

import hamron


def test_top_level_names_are_the_modules_own():
    from hamron.policy.registry import load_policy
    from hamron.sim.env import VectorEnv
    from hamron.sim.scenario import load_scenario
    from hamron.sim.simulator import Simulator

    assert (hamron.VectorEnv, hamron.load_scenario, hamron.load_policy, hamron.Simulator) == (
        VectorEnv, load_scenario, load_policy, Simulator,
    )  # fmt: skip
    assert set(hamron.__all__) == {*hamron._EXPORTS, "__version__"}
    for name in hamron.__all__:
        assert getattr(hamron, name) is not None, name


def test_import_hamron_is_cheap():
    code = "import sys, hamron; print(sorted(m for m in ('numba', 'torch', 'viser') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_readme_example_runs_from_the_top_level_names():
    from hamron import VectorEnv, load_policy, load_scenario

    sc = load_scenario("paper_default").with_robots(3)
    env = VectorEnv(sc, num_envs=2, seed=0)
    obs = env.reset()
    assert obs.lidar.shape == (2, 3, 230) and obs.nodes.shape == (2, 3, 18, 16)
    policy = load_policy("hamron_paper_default_3r", sc.sim)  # a shipped checkpoint, by name
    action = policy.act(obs.flat())
    assert action.shape == (6, 2) and np.isfinite(action).all()
    obs, reward, terminated, truncated, info = env.step(action.reshape(2, 3, 2))
    assert reward.shape == (2, 3) and np.isfinite(reward).all()


def test_parallel_env_defaults_to_the_papers_setting_and_takes_a_name():
    env = hamron.parallel_env()
    assert env.scenario.name == "paper_default" and len(env.possible_agents) == 3
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents)
    two = hamron.parallel_env("doorway", robots=2)
    assert two.scenario.name == "doorway" and two.possible_agents == ["robot_0", "robot_1"]
    assert len(two.scenario.walls) == len(hamron.load_scenario("doorway").walls) > 0
