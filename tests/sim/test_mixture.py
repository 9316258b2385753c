"""MixedVectorEnv: shares by largest remainders, node padding, each component stepping exactly as
its own VectorEnv would, save/restore, and the refusals of mixtures one policy cannot share."""

from __future__ import annotations

import numpy as np
import pytest

from hamron.sim.env import VectorEnv
from hamron.sim.mixture import MixedVectorEnv, component_seed, load_mixture, main_component, mixture_shares
from hamron.sim.scenario import ScenarioError
from tests.helpers import make_scenario


def small(max_steps: int = 12):
    """2 robots, 1 human (N = 3)."""
    sc = make_scenario(
        robots=[((-4.0, -4.0), (4.0, 4.0)), ((4.0, -4.0), (-4.0, 4.0))],
        humans=[((-5.0, 0.0), (5.0, 0.0))],
        max_steps=max_steps,
    )
    return sc.model_copy(update={"name": "small"})


def crowded(max_steps: int = 9):
    """2 robots (one fixed, one random), 4 random humans walking (N = 6), a wall; a shorter episode."""
    sc = make_scenario(
        robots=[((-5.0, 5.0), (5.0, -5.0))],
        walls=[(-2.0, 3.0, 2.0, 3.0)],
        human_mode="circle_crossing",
        random_humans=4,
        max_steps=max_steps,
    )
    return sc.with_robots(2).model_copy(update={"name": "crowded"})


# ------------------------------------------------------------------ shares


def test_shares_are_largest_remainders_with_one_each():
    assert mixture_shares([0.4, 0.2, 0.2, 0.2], 64) == [25, 13, 13, 13]  # quotas 25.6, 12.8 x 3
    assert mixture_shares([0.4, 0.2, 0.2, 0.2], 10) == [4, 2, 2, 2]
    assert mixture_shares([1, 1, 1], 4) == [2, 1, 1]  # a tie goes to the earlier component
    assert mixture_shares([1, 0, 1], 5) == [3, 0, 2]  # weight 0: no environment
    assert mixture_shares([100, 1, 1], 3) == [1, 1, 1]  # each weight > 0 gets one
    assert mixture_shares([100, 1, 1], 10) == [8, 1, 1]  # the minimum taken back from the largest
    assert mixture_shares([3], 7) == [7]
    for w in ([0.1, 0.7, 0.2], [5, 1, 1, 1, 2], [0.3, 0.3, 0.4]):
        for e in range(len(w), 40):
            n = mixture_shares(w, e)
            assert sum(n) == e and min(n) >= 1
            quota = e * np.asarray(w) / sum(w)
            assert np.all(np.abs(n - quota) < 1 + 1e-9) or min(quota) < 1  # within one of its quota
    assert main_component([0.2, 0.4, 0.4]) == 1


@pytest.mark.parametrize(
    ("weights", "num_envs", "match"),
    [
        ([1, 1, 1], 2, "3 scenarios with weight > 0 need at least 3 environments, not 2"),
        ([0, 0], 4, "positive, finite sum"),
        ([1, -1], 4, "weight of 1 must be a finite number >= 0, not -1"),
        ([1, float("nan")], 4, "weight of 1 must be a finite number >= 0, not nan"),
        ([1, float("inf")], 4, "finite number"),
        ([], 4, "at least one scenario"),
    ],
)
def test_bad_weights_are_refused(weights, num_envs, match):
    with pytest.raises(ValueError, match=match):
        mixture_shares(weights, num_envs)


# ------------------------------------------------------------------ stepping


def test_observations_are_padded_with_hidden_zero_nodes():
    env = MixedVectorEnv([small(), crowded()], [1, 1], num_envs=4, seed=0)
    obs = env.reset()
    assert env.num_nodes == 6 and obs.nodes.shape == (4, 2, 6, 16) and obs.mask.shape == (4, 2, 6)
    for _ in range(5):
        obs, *_ = env.step(np.full((4, 2, 2), 0.3))
        pad = obs.nodes[env.slices[0], :, 3:]  # small's nodes 3..5 do not exist
        assert not obs.mask[env.slices[0], :, 3:].any() and np.all(pad == 0)
        assert obs.mask[:, :, 0].all()  # the ego


def test_each_component_steps_as_its_own_vector_env_bit_for_bit():
    comps, weights, seed = [small(), crowded()], [0.5, 0.5], 7
    mix = MixedVectorEnv(comps, weights, num_envs=5, seed=seed, end_mode="respawn")
    alone = [
        VectorEnv(sc, n, seed=component_seed(seed, i), end_mode="respawn")
        for i, (sc, n) in enumerate(zip(comps, [3, 2], strict=True))
    ]
    assert [sl.stop - sl.start for sl in mix.slices] == [3, 2] and mix.max_steps.tolist() == [12, 12, 12, 9, 9]
    rng = np.random.default_rng(1)
    obs = mix.reset(seed=seed)
    parts = [e.reset(component_seed(seed, i)) for i, e in enumerate(alone)]
    assert_obs_equal(obs, parts, mix)
    mix.stagger(np.random.default_rng(5))  # the components in turn, from one generator
    stagger = np.random.default_rng(5)
    for e in alone:
        e.stagger(stagger)
    finals_seen = 0
    for _ in range(30):  # past both episode lengths: auto-resets and final observations
        act = rng.uniform(-1, 1, (5, 2, 2))
        obs, reward, term, trunc, info = mix.step(act)
        outs = [e.step(act[sl]) for e, sl in zip(alone, mix.slices, strict=True)]
        assert_obs_equal(obs, [o[0] for o in outs], mix)
        for k, name in ((1, "reward"), (2, "terminated"), (3, "truncated")):
            np.testing.assert_array_equal(
                (reward, term, trunc)[k - 1], np.concatenate([o[k] for o in outs]), err_msg=name
            )
        assert set(info) == set(outs[0][4])
        for key in info:
            if key != "final_obs":
                np.testing.assert_array_equal(info[key], np.concatenate([o[4][key] for o in outs]), err_msg=key)
        finals = [o[4]["final_obs"] for o in outs if o[4]["final_obs"] is not None]
        if finals:
            assert len(info["final_obs"].active) == info["env_done"].sum()
            assert_obs_equal(info["final_obs"], finals, mix)
            finals_seen += 1
        else:
            assert info["final_obs"] is None
    assert finals_seen >= 4


def assert_obs_equal(obs, parts, mix) -> None:
    rows = 0
    for p in parts:
        sl = slice(rows, rows + len(p.active))
        rows = sl.stop
        n = p.nodes.shape[-2]
        for name in ("lidar", "state", "active"):
            np.testing.assert_array_equal(getattr(obs, name)[sl], getattr(p, name), err_msg=name)
        np.testing.assert_array_equal(obs.nodes[sl, :, :n], p.nodes)
        np.testing.assert_array_equal(obs.mask[sl, :, :n], p.mask)
        assert np.all(obs.nodes[sl, :, n:] == 0) and not obs.mask[sl, :, n:].any()
    assert rows == len(obs.active) and obs.nodes.shape[-2] == mix.num_nodes


def test_state_dict_resumes_exactly_and_refuses_another_mixture():
    a = MixedVectorEnv([small(), crowded()], [2, 1], num_envs=3, seed=2)
    a.reset()
    act = np.full((3, 2, 2), 0.4)
    for _ in range(7):
        a.step(act)
    saved = a.state_dict()
    b = MixedVectorEnv([small(), crowded()], [2, 1], num_envs=3, seed=99)
    b.reset()
    b.load_state_dict(saved)
    for _ in range(15):
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        np.testing.assert_array_equal(oa.nodes, ob.nodes)
        np.testing.assert_array_equal(ra, rb)
    other = MixedVectorEnv([small(), crowded()], [1, 2], num_envs=3, seed=2)
    with pytest.raises(ValueError, match="saved for the components"):
        other.load_state_dict(saved)
    plain = VectorEnv(small(), 2)
    plain.reset()
    with pytest.raises(ValueError, match="saved by one scenario's VectorEnv"):
        other.load_state_dict(plain.state_dict())


def test_one_component_is_a_vector_env():
    mix, plain = MixedVectorEnv([small()], [1.0], num_envs=3, seed=4), VectorEnv(small(), 3, seed=4)
    np.testing.assert_array_equal(mix.reset().lidar, plain.reset().lidar)
    for _ in range(14):
        om, rm, *_ = mix.step(np.full((3, 2, 2), 0.5))
        op, rp, *_ = plain.step(np.full((3, 2, 2), 0.5))
        np.testing.assert_array_equal(om.nodes, op.nodes)
        np.testing.assert_array_equal(rm, rp)


# ------------------------------------------------------------------ refusals


def test_components_one_policy_cannot_share_are_refused_by_name():
    three = small().with_robots(3).model_copy(update={"name": "three"})
    with pytest.raises(ValueError, match="component 'three' has 3 robots, 'small' has 2"):
        MixedVectorEnv([small(), three], [1, 1], num_envs=2)
    rays = crowded().model_copy(
        update={
            "sim": crowded().sim.model_copy(update={"lidar": crowded().sim.lidar.model_copy(update={"num_rays": 90})})
        }
    )
    with pytest.raises(ValueError, match=r"component 'crowded' has sim.lidar = .*num_rays=90"):
        MixedVectorEnv([small(), rays], [1, 1], num_envs=2)
    horizon = crowded().model_copy(
        update={
            "sim": crowded().sim.model_copy(
                update={"detection": crowded().sim.detection.model_copy(update={"horizon": 3})}
            )
        }
    )
    with pytest.raises(ValueError, match="component 'crowded' has sim.detection"):
        MixedVectorEnv([small(), horizon], [1, 1], num_envs=2)
    planned = crowded().with_planner(crowded().sim.planner.model_copy(update={"enabled": True}))
    with pytest.raises(ValueError, match="component 'crowded' has sim.planner"):
        MixedVectorEnv([small(), planned], [1, 1], num_envs=2)
    with pytest.raises(ValueError, match="two components are named 'small'"):
        MixedVectorEnv([small(), small()], [1, 1], num_envs=2)


def test_load_mixture_names_the_unknown_scenario():
    with pytest.raises(ScenarioError, match="scenario_mix: unknown scenario 'no_such_layout'"):
        load_mixture({"paper_default": 1.0, "no_such_layout": 1.0})
    mix = load_mixture({"paper_default": 1.0, "corridor": 0.5}, robots=2)
    assert [sc.num_robots for sc in mix.values()] == [2, 2] and list(mix) == ["paper_default", "corridor"]
