"""Golden cases of the whole step: collisions, reward equations, episodes, determinism."""

import numpy as np
import pytest

from hamron.sim.env import VectorEnv
from hamron.sim.scenario import list_scenarios, load_scenario
from hamron.sim.simulator import Simulator
from hamron.sim.state import (
    COLLISION_HUMAN,
    COLLISION_OBSTACLE,
    COLLISION_ROBOT,
    COLLISION_WALL,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)
from tests.helpers import make_scenario

FORWARD = np.array([1.0, 0.0])  # full speed along the robot's own x axis (its yaw)


def run(sc, actions, num_envs=1, seed=0):
    sim = Simulator(sc, num_envs)
    rng = np.random.default_rng(seed)
    st, obs = sim.reset(rng)
    outs = []
    for a in actions:
        st, out = sim.step(st, np.broadcast_to(a, (num_envs, sim.R, 2)).copy(), rng)
        outs.append(out)
    return sim, st, outs


def test_robot_driven_into_wall_at_full_speed_collides():
    sc = make_scenario(robots=[((4.0, 0.0), (5.5, 0.0))], walls=[(5.0, -2.0, 5.0, 2.0)], end_mode="remove")
    sim = Simulator(sc, 1, auto_reset=False)  # the removed robot stays where it stopped
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    outs = []
    for _ in range(4):
        st, out = sim.step(st, np.broadcast_to(FORWARD, (1, 1, 2)).copy(), rng)
        outs.append(out)
    kinds = [int(o.outcome[0, 0]) for o in outs]
    assert kinds == [RUNNING, RUNNING, COLLISION_WALL, RUNNING]  # 4.25, 4.5, then 4.75 would cross 4.7
    assert outs[2].reward[0, 0] == -1.0 and outs[2].terminated[0, 0]
    # It stopped at the contact point (centre one radius from the wall), not beyond.
    np.testing.assert_allclose(st.robot_pos[0, 0], [5.0 - 0.3, 0.0], atol=1e-12)


def test_no_tunnelling_through_a_thin_wall_at_high_speed():
    sc = make_scenario(robots=[((-3.0, 0.0), (3.0, 0.0))], walls=[(0.0, -1.0, 0.0, 1.0)], robot={"pref_speed": 20.0})
    _, _, outs = run(sc, [np.array([20.0, 0.0])])  # 5 m in one step, across the wall
    assert outs[0].outcome[0, 0] == COLLISION_WALL


def test_no_tunnelling_past_a_small_obstacle():
    sc = make_scenario(robots=[((-3.0, 0.0), (3.0, 0.5))], obstacles=[(0.0, 0.0, 0.05)], robot={"pref_speed": 24.0})
    _, _, outs = run(sc, [np.array([24.0, 0.0])])
    assert outs[0].outcome[0, 0] == COLLISION_OBSTACLE


def test_collision_kinds_human_and_robot():
    sc = make_scenario(robots=[((-2.0, 0.0), (5.0, 0.0)), ((2.0, 3.0), (-5.0, 3.0))], humans=[((-1.0, 0.05), (-1.0, 0.05))])
    _, _, outs = run(sc, [FORWARD] * 3)
    assert COLLISION_HUMAN in [int(o.outcome[0, 0]) for o in outs]
    sc = make_scenario(robots=[((-1.0, 0.0), (5.0, 0.0)), ((1.0, 0.0), (-5.0, 0.0))])
    _, _, outs = run(sc, [FORWARD] * 3)  # gap 1.4 m closing at 0.5 m a step: contact in step 3
    assert outs[2].outcome[0, 0] == COLLISION_ROBOT and outs[2].outcome[0, 1] == COLLISION_ROBOT


def test_potential_reward_equals_progress():
    sc = make_scenario(robots=[((-4.0, 0.0), (4.0, 0.0))], reward={"prediction": False})
    sim, st, outs = run(sc, [FORWARD * 0.8, np.array([0.0, 0.5])])
    assert outs[0].reward[0, 0] == pytest.approx(0.8 * 0.25)  # d(t-1) - d(t), straight at the goal
    d_before = 8.0 - 0.2
    d_after = np.hypot(d_before, 0.5 * 0.25)  # sideways: moved away a little
    assert outs[1].reward[0, 0] == pytest.approx(d_before - d_after)
    assert outs[1].terms["reward/potential"][0, 0] == pytest.approx(d_before - d_after)


def test_success_reward_and_goal_reached_during_the_step():
    sc = make_scenario(robots=[((0.0, 0.0), (0.5, 0.0))])
    _, st, outs = run(sc, [FORWARD])
    o = outs[0]
    assert o.outcome[0, 0] == SUCCESS and o.reward[0, 0] == 10.0 and o.terminated[0, 0]
    assert o.terms["reward/success"][0, 0] == 10.0 and o.terms["reward/potential"][0, 0] == 0.0


def reference_r_pred(robot_pos, r_robot, entities, horizon=5, dt=0.25, r_c=-1.0):
    """Eq. 2 literally: min over entities j and steps k of 1[overlap with j's k-th prediction] r_c / 2^k."""
    best = 0.0
    for pos, vel, r in entities:
        for k in range(1, horizon + 1):
            p = np.asarray(pos) + k * dt * np.asarray(vel)
            if np.linalg.norm(p - robot_pos) < r_robot + r:
                best = min(best, r_c / 2**k)
    return best


def test_prediction_reward_equals_equation_2():
    # A standing robot and a human walking at it: after two detections its velocity is known.
    sc = make_scenario(robots=[((0.0, 0.0), (0.0, -5.0))], humans=[((2.6, 0.0), (-5.0, 0.0))], human={"pref_speed": 1.0})
    sim = Simulator(sc, 1)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    zero = np.zeros((1, 1, 2))
    seen = []
    for _ in range(7):  # the human closes in; contact would come later
        prev_h = st.human_pos[0, 0].copy()
        st, out = sim.step(st, zero, rng)
        v_est = (st.human_pos[0, 0] - prev_h) / sim.cfg.dt
        seen.append((out, [(st.human_pos[0, 0].copy(), v_est, 0.3)]))
    assert seen[0][0].terms["reward/prediction"][0, 0] == 0.0  # first sight: no velocity yet
    nonzero = 0
    for out, ents in seen[1:]:
        expect = reference_r_pred(st.robot_pos[0, 0], 0.3, ents)
        assert out.terms["reward/prediction"][0, 0] == pytest.approx(expect, abs=1e-9)
        assert out.reward[0, 0] == pytest.approx(out.terms["reward/potential"][0, 0] + expect)
        nonzero += expect < 0
    assert not any(o.terminated.any() for o, _ in seen)
    assert nonzero >= 1  # the case exercised the penalty


@pytest.mark.parametrize("see_robots", [False, True])
def test_humans_see_robots_only_when_the_scenario_says_so(see_robots):
    # A human walks past a standing robot 0.5 m off its line: bodies of 0.3 m touch below 0.6.
    sc = make_scenario(
        robots=[((0.0, 0.5), (0.0, 5.5))], humans=[((-4.0, 0.0), (4.0, 0.0))], human={"see_robots": see_robots},
        end_mode="remove",
    )
    sim = Simulator(sc, 1, auto_reset=False)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    gaps, outcomes = [], []
    for _ in range(30):
        st, out = sim.step(st, np.zeros((1, 1, 2)), rng)
        gaps.append(np.linalg.norm(st.human_pos[0, 0] - st.robot_pos[0, 0]))
        outcomes.append(int(out.outcome[0, 0]))
    if see_robots:  # the robot repels it as a human would: it swerves and passes clear
        assert min(gaps) > 0.6 and COLLISION_HUMAN not in outcomes and st.human_pos[0, 0, 1] < -0.05
    else:  # the paper's setting: the crowd does not see robots; it walks straight into this one
        assert min(gaps) < 0.51 and COLLISION_HUMAN in outcomes and abs(st.human_pos[0, 0, 1]) < 1e-9
    assert st.human_pos[0, 0, 0] > 2.5  # either way it walks on toward its goal


def test_terminated_and_truncated_kept_apart_and_timeouts():
    sc = make_scenario(robots=[((-4.0, 0.0), (4.0, 0.0))], max_steps=5)
    _, _, outs = run(sc, [np.zeros(2)] * 5)
    assert not any(o.terminated.any() for o in outs)
    assert [bool(o.truncated[0, 0]) for o in outs] == [False] * 4 + [True]
    assert outs[-1].outcome[0, 0] == TIMEOUT and outs[-1].env_done[0] and outs[-1].final_obs is not None
    assert outs[-1].ep_steps[0, 0] == 5


def test_respawn_mode_gives_a_new_start_and_goal():
    sc = make_scenario(robots=[((0.0, 0.0), (0.5, 0.0)), ((-4, -4), (4, 4))])
    sim, st, outs = run(sc, [FORWARD])
    assert outs[0].outcome[0, 0] == SUCCESS and outs[0].reset_agents[0, 0] and not outs[0].reset_agents[0, 1]
    assert st.robot_active[0, 0] and st.ep_steps[0, 0] == 0  # back, with fresh counters
    # A fixed robot's new episode is its own: back at its start, the same goal ahead of it.
    np.testing.assert_array_equal(st.robot_pos[0, 0], [0.0, 0.0])
    np.testing.assert_array_equal(st.robot_goal[0, 0], [0.5, 0.0])
    assert st.goal_dist[0, 0] == 0.5 and np.isfinite(st.robot_pos[0, 1]).all()


def test_random_robots_respawn_somewhere_else():
    sc = load_scenario("open_crossing").with_robots(2)
    sim = Simulator(sc, 1)
    rng = np.random.default_rng(3)
    st, _ = sim.reset(rng)
    st.robot_goal[0, 0] = st.robot_pos[0, 0] + [0.2, 0.0]
    before = st.robot_pos[0, 0].copy()
    st2, out = sim.step(st, np.zeros((1, 2, 2)), rng)
    assert out.outcome[0, 0] == SUCCESS
    assert np.linalg.norm(st2.robot_goal[0, 0] - st2.robot_pos[0, 0]) >= sc.sim.robot.min_goal_distance
    assert not np.allclose(st2.robot_pos[0, 0], before)


def test_remove_mode_removes_and_ends_when_all_done():
    sc = make_scenario(robots=[((0.0, 0.0), (0.5, 0.0)), ((-4, -4), (-4, -3.5))], end_mode="remove")
    sim, st, outs = run(sc, [FORWARD])
    assert outs[0].env_done[0]  # both reached their goals in the first step
    sc = make_scenario(robots=[((0.0, 0.0), (0.5, 0.0)), ((-4, -4), (4, 4))], end_mode="remove")
    sim, st, outs = run(sc, [FORWARD, FORWARD])
    assert not st.robot_active[0, 0] and st.robot_active[0, 1]
    assert not outs[1].obs.mask[0, 1, 1]  # the removed robot is no longer detected
    assert outs[1].reward[0, 0] == 0.0 and not outs[1].terminated[0, 0]


def test_actions_clipped_to_preferred_speed_and_yaw_follows_velocity():
    sc = make_scenario(robots=[((-4.0, 0.0), (4.0, 4.0))])
    _, st, outs = run(sc, [np.array([3.0, 4.0])])
    assert np.linalg.norm(st.robot_vel[0, 0]) == pytest.approx(1.0)
    v = st.robot_vel[0, 0]
    assert st.robot_yaw[0, 0] == pytest.approx(np.arctan2(v[1], v[0]))


def test_bad_actions_refused():
    sc = make_scenario(robots=[((-4.0, 0.0), (4.0, 0.0))])
    sim = Simulator(sc, 1)
    st, _ = sim.reset(np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        sim.step(st, np.zeros((1, 2, 2)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="NaN"):
        sim.step(st, np.full((1, 1, 2), np.nan), np.random.default_rng(0))


def test_step_does_not_modify_its_input_state():
    sc = load_scenario("paper_default")
    sim = Simulator(sc, 2)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    snapshot = st.copy()
    sim.step(st, np.ones((2, 3, 2)), rng)
    for name in vars(st):
        np.testing.assert_array_equal(getattr(st, name), getattr(snapshot, name))


def trajectory(seed, steps=60):
    env = VectorEnv(load_scenario("paper_default"), num_envs=3, seed=seed)
    obs = env.reset()
    rng = np.random.default_rng(123)
    pos = []
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-1, 1, (3, 3, 2)))
        pos.append(np.concatenate([env.state.robot_pos.ravel(), env.state.human_pos.ravel(), obs.lidar.ravel()]))
    return np.array(pos)


def test_determinism_same_seed_same_trajectory_different_seed_differs():
    a, b, c = trajectory(7), trajectory(7), trajectory(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def assert_spawn_clear(st, radius=0.3):
    """Robots, their goals and humans clear of obstacles; robots clear of each other and of humans."""
    rp, hp, ob = st.robot_pos, st.human_pos, st.obstacles
    R = rp.shape[1]
    d_ro = np.linalg.norm(rp[:, :, None] - ob[:, None, :, :2], axis=-1) - ob[:, None, :, 2] - radius
    d_ho = np.linalg.norm(hp[:, :, None] - ob[:, None, :, :2], axis=-1) - ob[:, None, :, 2] - radius
    d_gr = np.linalg.norm(st.robot_goal[:, :, None] - ob[:, None, :, :2], axis=-1) - ob[:, None, :, 2] - radius
    d_rr = np.linalg.norm(rp[:, :, None] - rp[:, None], axis=-1) + np.eye(R) * 99 - 2 * radius
    d_rh = np.linalg.norm(rp[:, :, None] - hp[:, None], axis=-1) - 2 * radius
    for d in (d_ro, d_ho, d_gr, d_rr, d_rh):
        assert (d > 0).all()


def test_spawns_do_not_overlap():
    sc = load_scenario("paper_default").with_robots(10)
    sim = Simulator(sc, 64)
    st, _ = sim.reset(np.random.default_rng(0))
    assert_spawn_clear(st)
    assert (np.abs(st.robot_pos) <= 6 - 0.3).all()
    assert (np.linalg.norm(st.robot_goal - st.robot_pos, axis=-1) >= 8.0).all()


def test_an_unlucky_layout_is_redrawn_not_raised(monkeypatch):
    # A draw in which one environment's humans find no free spot (it happened once in 3M training
    # steps on paper_default) must cost that environment a fresh layout, not end the run.
    import hamron.sim.simulator as simulator

    real, calls = simulator.spawn_humans, []

    def unlucky_once(rng, envs, *args):
        real(rng, envs, *args)
        calls.append(envs.tolist())
        if len(calls) == 1:
            args[-1][1] = False  # found[1]: env 1 failed

    sc = load_scenario("paper_default")
    lucky, _ = Simulator(sc, 4).reset(np.random.default_rng(0))
    monkeypatch.setattr(simulator, "spawn_humans", unlucky_once)
    st, _ = Simulator(sc, 4).reset(np.random.default_rng(0))
    assert calls == [[0, 1, 2, 3], [1]]  # only env 1 drew again
    assert_spawn_clear(st)
    others = [0, 2, 3]
    for field in ("obstacles", "human_pos", "robot_pos", "robot_goal"):
        np.testing.assert_array_equal(getattr(st, field)[others], getattr(lucky, field)[others])
    assert not np.allclose(st.obstacles[1], lucky.obstacles[1])  # a new layout, obstacles too


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_steps_200_steps_without_nan(name):
    sc = load_scenario(name)
    env = VectorEnv(sc, num_envs=2, seed=0)
    obs = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (2, env.num_robots, 2)))
        for a in (obs.lidar, obs.state, obs.nodes, reward, env.state.human_pos, env.state.robot_pos):
            assert np.isfinite(a).all()
        assert (obs.lidar >= 0).all() and (obs.lidar <= sc.sim.lidar.max_range + 1e-6).all()
        assert (np.abs(env.state.human_pos) < sc.arena_size / 2).all()  # nobody leaves the arena


def test_without_auto_reset_the_final_state_stays():
    sc = make_scenario(robots=[((-4.0, 0.0), (4.0, 0.0))], max_steps=3)
    sim = Simulator(sc, 1, auto_reset=False)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    for _ in range(3):
        st, out = sim.step(st, np.broadcast_to(FORWARD, (1, 1, 2)).copy(), rng)
    assert out.env_done[0] and st.t[0] == 3 and not out.reset_agents.any()
    np.testing.assert_allclose(st.robot_pos[0, 0], [-4.0 + 3 * 0.25, 0.0])
    np.testing.assert_allclose(out.obs.state[0, 0, 5:7], st.robot_pos[0, 0], atol=1e-6)  # the last observation
