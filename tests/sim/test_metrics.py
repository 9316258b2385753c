import math

import numpy as np
import pytest

from hamron.sim.metrics import EpisodeLog, intrusion_percent, outcome_counts, summarize, wilson
from hamron.sim.state import COLLISION_HUMAN, COLLISION_WALL, RUNNING, SUCCESS, TIMEOUT


def test_summary_of_hand_made_episodes():
    outcome = np.array([SUCCESS, SUCCESS, COLLISION_HUMAN, COLLISION_WALL, TIMEOUT])
    steps = np.array([40, 60, 10, 20, 100])
    length = np.array([10.0, 14.0, 2.0, 5.0, 20.0])
    intrusions = np.array([4, 0, 10, 0, 50])
    m = summarize(outcome, steps, length, intrusions, dt=0.25)
    assert m["success"].mean == pytest.approx(0.4)
    assert m["collision"].mean == pytest.approx(0.4)
    assert m["collision_human"].mean == pytest.approx(0.2) and m["collision_robot"].mean == 0
    assert m["timeout"].mean == pytest.approx(0.2)
    assert m["travel_time"].mean == pytest.approx((40 + 60) / 2 * 0.25)  # successful only
    assert m["travel_length"].mean == pytest.approx(12.0)
    assert m["intrusion_ratio"].mean == pytest.approx(100 * np.mean([0.1, 0, 1.0, 0, 0.5]))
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
    log.add(outcome, z, z * 1.0, z * 0, where=np.array([[True, True], [False, False]]))
    assert log.outcome == [SUCCESS] and log.steps == [2]


def test_outcome_counts_count_each_kind_and_leave_running_out():
    outcome = np.array([RUNNING, SUCCESS, SUCCESS, COLLISION_HUMAN, COLLISION_WALL, COLLISION_WALL, TIMEOUT])
    counts = outcome_counts(outcome)
    assert counts == {
        "success": 2, "collision": 3, "timeout": 1,
        "collision_human": 1, "collision_robot": 0, "collision_obstacle": 0, "collision_wall": 2,
    }  # fmt: skip
    assert sum(counts[k] for k in ("success", "collision", "timeout")) == len(outcome) - 1


def test_episode_log_counts_and_intrusion_are_its_summarys():
    log = EpisodeLog(dt=0.25)
    assert log.counts()["success"] == 0 and math.isnan(log.mean_intrusion_percent())
    outcome = np.array([SUCCESS, COLLISION_HUMAN, TIMEOUT, RUNNING])
    steps = np.array([40, 10, 100, 7])
    intrusions = np.array([4, 10, 0, 7])
    log.add(outcome, steps, steps * 0.5, intrusions)
    assert log.counts() == outcome_counts(outcome[:3])
    # 10% and 100% and 0%, averaged over the three finished robot-episodes (not pooled over steps).
    assert log.mean_intrusion_percent() == pytest.approx(110 / 3)
    assert log.mean_intrusion_percent() == pytest.approx(log.summary()["intrusion_ratio"].mean)
    np.testing.assert_allclose(intrusion_percent(np.array([0, 3]), np.array([0, 12])), [0.0, 25.0])
