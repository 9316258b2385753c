"""A policy trained with global waypoints takes them wherever it runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from hamron.cli import main as hamron_main
from hamron.evaluate import evaluate
from hamron.policy.base import scenario_for
from hamron.policy.checkpoint import POLICY_FILE, load_checkpoint_policy, trained_planner
from hamron.sim.env import VectorEnv
from hamron.sim.scenario import load_scenario
from hamron.train.ppo import Trainer
from tests.helpers import save_network_checkpoint
from tests.train.test_ppo import tiny_config, tiny_scenario


def test_training_with_waypoints_plans_and_the_checkpoint_says_so(tmp_path):
    t = Trainer(tiny_config(waypoints=True, total_steps=16 * 2 * 2), tmp_path / "run", scenario=tiny_scenario())
    assert t.scenario.sim.planner.enabled and t.env.state.plans is not None
    t.train(progress=False)
    policy = load_checkpoint_policy(tmp_path / "run" / POLICY_FILE, t.scenario.sim)
    assert policy.planner is not None and policy.planner.enabled
    plain = Trainer(tiny_config(total_steps=16 * 2 * 2), tmp_path / "plain", scenario=tiny_scenario())
    assert plain.env.state.plans is None
    plain.train(progress=False)
    assert load_checkpoint_policy(tmp_path / "plain" / POLICY_FILE, plain.scenario.sim).planner is None


def test_goal_in_sight_trains_into_the_checkpoint_and_needs_waypoints(tmp_path):
    with pytest.raises(ValidationError, match="goal_in_sight: it changes the waypoints, so it needs waypoints on"):
        tiny_config(goal_in_sight=True)
    t = Trainer(tiny_config(waypoints=True, goal_in_sight=True, total_steps=16 * 2 * 2), tmp_path / "run", scenario=tiny_scenario())
    assert t.scenario.sim.planner.goal_in_sight
    t.train(progress=False)
    planner = load_checkpoint_policy(tmp_path / "run" / POLICY_FILE, t.scenario.sim).planner
    assert planner.enabled and planner.goal_in_sight
    # without the option a scenario keeps its own setting
    assert not Trainer(tiny_config(waypoints=True), tmp_path / "other", scenario=tiny_scenario()).scenario.sim.planner.goal_in_sight


def test_a_waypoint_checkpoint_turns_the_planner_on_whatever_the_scenario_says(tmp_path, capsys):
    doorway = load_scenario("doorway")
    assert not doorway.sim.planner.enabled
    trained = doorway.with_planner(doorway.sim.planner.model_copy(update={"enabled": True, "lookahead": 1.0}))
    save_network_checkpoint(tmp_path / "wp", "hamron", trained)
    policy = load_checkpoint_policy(tmp_path / "wp", doorway.sim)
    assert policy.planner.lookahead == 1.0
    sc = scenario_for(policy, doorway)
    assert sc.sim.planner.enabled and sc.sim.planner.lookahead == 1.0
    # evaluate() runs it with the planner: the same figures as on the planning scenario itself
    a = evaluate(policy, doorway, episodes=2, seed=4).summary()
    b = evaluate(policy, sc, episodes=2, seed=4).summary()
    assert a == b
    policy.planner = None
    c = evaluate(policy, doorway, episodes=2, seed=4).summary()
    assert c != a  # (the planner changes what the robots observe, so what they do)
    assert hamron_main(["simulate", "--scenario", "doorway", "--policy", str(tmp_path / "wp"), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["waypoints"] is True
    assert hamron_main(["simulate", "--scenario", "doorway", "--policy", "orca", "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["waypoints"] is False


def test_orca_with_waypoints_steers_at_them():
    """A planning scenario gives any policy the planner's waypoint as its goal (ORCA's
    baseline row with waypoints), and a baseline has no planner of its own."""
    from hamron.policy.registry import load_policy

    sc = load_scenario("doorway")
    planned = sc.with_planner(sc.sim.planner.model_copy(update={"enabled": True}))
    env = VectorEnv(planned, num_envs=1, seed=0)
    obs = env.reset()
    wp = env.state.plans.waypoint[0]
    rel = wp - env.state.robot_pos[0]
    c, s = np.cos(env.state.robot_yaw[0]), np.sin(env.state.robot_yaw[0])
    np.testing.assert_allclose(obs.state[0, :, 0], c * rel[:, 0] + s * rel[:, 1], atol=1e-5)
    orca = load_policy("orca", planned.sim)
    assert trained_planner({"scenario": planned.model_dump(mode="json")}) is not None
    assert orca.planner is None  # a baseline takes the planner only from the scenario
    log = evaluate(orca, planned, episodes=3, seed=0)
    assert len(log) == 9


def test_collision_reward_replaces_every_training_scenarios_own(tmp_path):
    mix = {"paper_default": 0.5, "doorway": 0.5}
    cfg = tiny_config(scenario_mix=mix, collision_reward=-3.0, waypoints=True, robots=2)
    t = Trainer(cfg, tmp_path / "mix")
    assert [sc.sim.reward.collision for sc in t.mix_scenarios.values()] == [-3.0, -3.0]
    assert all(sc.sim.planner.enabled for sc in t.mix_scenarios.values())  # the other settings still apply
    assert all(env.sim.cfg.reward.collision == -3.0 for env in t.env.envs)  # what the simulators reward
    # without it a scenario keeps its own, and a value that is not a number is refused by name
    assert Trainer(tiny_config(), tmp_path / "own", scenario=tiny_scenario()).scenario.sim.reward.collision == tiny_scenario().sim.reward.collision
    with pytest.raises(ValidationError, match="collision_reward"):
        tiny_config(collision_reward=float("nan"))
