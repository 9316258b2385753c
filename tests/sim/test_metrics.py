import math

import numpy as np
import pytest

from hamron.sim.metrics import (
    MEANS,
    RATES,
    EpisodeLog,
    format_table,
    intrusion_percent,
    metrics_to_json,
    outcome_counts,
    summarize,
    wilson,
)
from hamron.sim.scenario import load_scenario
from hamron.sim.simulator import Simulator
from hamron.sim.state import COLLISION_HUMAN, COLLISION_WALL, RUNNING, SUCCESS, TIMEOUT
from tests.helpers import make_scenario


def test_summary_of_hand_made_episodes():
    outcome = np.array([SUCCESS, SUCCESS, COLLISION_HUMAN, COLLISION_WALL, TIMEOUT])
    steps = np.array([40, 60, 10, 20, 100])
    length = np.array([10.0, 14.0, 2.0, 5.0, 20.0])
    intrusions = np.array([4, 0, 10, 0, 50])
    intrusions_pred = np.array([8, 6, 0, 20, 25])
    m = summarize(outcome, steps, length, intrusions, intrusions_pred, dt=0.25)
    assert tuple(m) == RATES + MEANS
    assert m["success"].mean == pytest.approx(0.4)
    assert m["collision"].mean == pytest.approx(0.4)
    assert m["collision_human"].mean == pytest.approx(0.2) and m["collision_robot"].mean == 0
    assert m["timeout"].mean == pytest.approx(0.2)
    assert m["travel_time"].mean == pytest.approx((40 + 60) / 2 * 0.25)  # successful only
    assert m["travel_length"].mean == pytest.approx(12.0) and m["travel_length"].n == 2
    # Over every robot-episode, the short collisions and the long timeout included.
    assert m["travel_length_all"].mean == pytest.approx((10 + 14 + 2 + 5 + 20) / 5) and m["travel_length_all"].n == 5
    assert m["intrusion_ratio"].mean == pytest.approx(100 * np.mean([0.1, 0, 1.0, 0, 0.5]))
    assert m["intrusion_ratio_pred"].mean == pytest.approx(100 * np.mean([0.2, 0.1, 0, 1.0, 0.25]))
    for v in m.values():
        assert v.low <= v.mean <= v.high


def test_wilson_interval_known_value():
    m = wilson(69, 100)
    assert m.low == pytest.approx(0.5932, abs=1e-3) and m.high == pytest.approx(0.7730, abs=1e-3)
    assert wilson(0, 10).low == 0.0


def test_episode_log_collects_only_ended_robot_episodes():
    log = EpisodeLog(dt=0.25)
    outcome = np.array([[RUNNING, SUCCESS], [TIMEOUT, RUNNING]], np.int8)
    z = np.array([[1, 2], [3, 4]])
    log.add(outcome, z, z * 1.0, z * 0, z + 10, where=np.array([[True, True], [False, False]]))
    assert log.outcome == [SUCCESS] and log.steps == [2] and log.intrusions_pred == [12]


def test_outcome_counts_count_each_kind_and_leave_running_out():
    outcome = np.array([RUNNING, SUCCESS, SUCCESS, COLLISION_HUMAN, COLLISION_WALL, COLLISION_WALL, TIMEOUT])
    counts = outcome_counts(outcome)
    assert counts == {
        "success": 2, "collision": 3, "timeout": 1,
        "collision_human": 1, "collision_robot": 0, "collision_obstacle": 0, "collision_wall": 2,
    }  # fmt: skip
    assert sum(counts[k] for k in ("success", "collision", "timeout")) == len(outcome) - 1


def test_episode_log_counts_and_means_are_its_summarys():
    log = EpisodeLog(dt=0.25)
    assert log.counts()["success"] == 0 and all(math.isnan(v) for v in log.means().values())
    outcome = np.array([SUCCESS, COLLISION_HUMAN, TIMEOUT, RUNNING])
    steps = np.array([40, 10, 100, 7])
    intrusions = np.array([4, 10, 0, 7])
    intrusions_pred = np.array([0, 5, 30, 7])
    log.add(outcome, steps, steps * 0.5, intrusions, intrusions_pred)
    assert log.counts() == outcome_counts(outcome[:3])
    means = log.means()
    # 10% and 100% and 0%, averaged over the three finished robot-episodes (not pooled over steps).
    assert means["intrusion_ratio"] == pytest.approx(110 / 3)
    assert means["intrusion_ratio_pred"] == pytest.approx((0 + 50 + 30) / 3)
    assert means["travel_length"] == pytest.approx(20.0) and means["travel_length_all"] == pytest.approx(25.0)
    assert means["travel_time"] == pytest.approx(10.0)
    summary = log.summary()
    assert set(means) == set(MEANS) and all(means[k] == pytest.approx(summary[k].mean) for k in MEANS)
    np.testing.assert_allclose(intrusion_percent(np.array([0, 3]), np.array([0, 12])), [0.0, 25.0])


def test_json_and_table_carry_every_figure():
    log = EpisodeLog(dt=0.25)
    log.add(
        np.array([SUCCESS, TIMEOUT]), np.array([40, 100]), np.array([9.0, 3.0]), np.array([4, 0]), np.array([2, 50])
    )
    summary = log.summary()
    js = metrics_to_json(summary)
    assert list(js) == list(RATES + MEANS)
    assert js["travel_length_all"] == {
        "mean": 6.0,
        "low": pytest.approx(-32.119, abs=1e-3),
        "high": pytest.approx(44.119, abs=1e-3),
        "n": 2,
    }
    assert js["intrusion_ratio_pred"]["mean"] == pytest.approx(27.5)
    table = format_table(summary).splitlines()
    assert [line.split()[0] for line in table[1:]] == list(RATES + MEANS)


def predicted_intrusions_by_hand(states, sim) -> int:
    """Steps begun inside a detected human's k-th constant-velocity predicted disc (k = 1..horizon),
    counted by a plain loop over the states each step began from (one robot, environment 0)."""
    cfg, count = sim.cfg, 0
    det, dt = cfg.detection, cfg.dt
    seen_before = np.zeros(sim.H, bool)
    for t, st in enumerate(states):
        r, rr, yaw = st.robot_pos[0, 0], st.robot_radius[0, 0], st.robot_yaw[0, 0]
        hit = False
        for h in range(sim.H):
            q, rh = st.human_pos[0, h], st.human_radius[0, h]
            d = q - r
            bearing = math.atan2(d[1], d[0]) - yaw
            bearing = math.atan2(math.sin(bearing), math.cos(bearing))
            visible = np.hypot(*d) <= det.max_range and (
                det.fov_deg >= 360 or abs(bearing) <= math.radians(det.fov_deg) / 2
            )
            if visible:
                v = (q - states[t - 1].human_pos[0, h]) / dt if seen_before[h] else np.zeros(2)
                hit |= any(np.hypot(*(q + v * k * dt - r)) < rr + rh for k in range(1, det.horizon + 1))
            seen_before[h] = visible
        count += hit
    return count


def walk_at_a_standing_robot(fov_deg: float) -> tuple[EpisodeLog, int]:
    """A standing robot (goal straight down) and a human walking at it from 2.6 m on its left,
    for a 7-step episode that ends in a timeout before they touch: the episode log, and the
    predicted intrusions counted by hand."""
    sc = make_scenario(
        robots=[((0.0, 0.0), (0.0, -5.0))], humans=[((2.6, 0.0), (-5.0, 0.0))], human={"pref_speed": 1.0},
        max_steps=7, end_mode="remove", detection={"fov_deg": fov_deg},
    )  # fmt: skip
    sim = Simulator(sc, 1, auto_reset=False)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    log, states = EpisodeLog(dt=sim.cfg.dt), []
    while not len(log):
        states.append(st)
        st, out = sim.step(st, np.zeros((1, 1, 2)), rng)
        log.add(out.outcome, out.ep_steps, out.ep_length, out.ep_intrusions, out.ep_intrusions_pred)
    assert log.outcome == [TIMEOUT] and log.steps == [7] == [len(states)]
    return log, predicted_intrusions_by_hand(states, sim)


def test_predicted_intrusions_count_steps_begun_inside_a_visible_humans_predicted_disc():
    log, by_hand = walk_at_a_standing_robot(fov_deg=360.0)
    # The human, at about 1 m/s, is predicted into the robot from the 6th state on (its 5th
    # predicted disc, then its 4th); its own disc stays over 0.7 m clear, so no intrusion by
    # distance; the state after the last step is not judged.
    assert log.intrusions_pred == [by_hand] == [2]
    assert log.intrusions == [0]
    m = log.summary()
    assert m["intrusion_ratio_pred"].mean == pytest.approx(100 * 2 / 7) and m["intrusion_ratio"].mean == 0.0


def test_a_human_the_robot_does_not_detect_is_no_predicted_intrusion():
    # The same walk; the robot faces its goal (straight down) and its FoV2 of 90 degrees misses a
    # human coming from its left.
    log, by_hand = walk_at_a_standing_robot(fov_deg=90.0)
    assert log.intrusions_pred == [by_hand] == [0]


def test_predicted_intrusions_over_random_episodes_match_the_loop():
    # Robots driving straight at their goals through paper_default's crowd, respawned on arrival
    # or collision: every robot-episode's count equals the plain loop over its states.
    sc = load_scenario("paper_default").with_robots(1)
    sim = Simulator(sc, 1)
    rng = np.random.default_rng(3)
    st, _ = sim.reset(rng)
    states, found = [], []
    for _ in range(300):
        states.append(st)
        goal = st.robot_goal[0, 0] - st.robot_pos[0, 0]
        c, s = math.cos(st.robot_yaw[0, 0]), math.sin(st.robot_yaw[0, 0])
        act = np.array([[[c * goal[0] + s * goal[1], -s * goal[0] + c * goal[1]]]])  # at the goal, clipped
        st, out = sim.step(st, act, rng)
        if out.outcome[0, 0] != RUNNING:
            found.append(
                (
                    int(out.ep_intrusions_pred[0, 0]),
                    predicted_intrusions_by_hand(states, sim),
                    int(out.ep_intrusions[0, 0]),
                )
            )
            states = []  # a respawned robot, or a new episode, starts with no tracks
    assert len(found) >= 5
    assert [f[0] for f in found] == [f[1] for f in found]
    assert sum(f[0] for f in found) > 0 and [f[0] for f in found] != [f[2] for f in found]
