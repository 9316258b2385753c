"""The world drawing's predictions: each active robot's predicted trajectories of what it sees,
turned from its robot frame into the world frame, drawn as the ``predictions`` line strips."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from hamron.recording.reader import entity_paths
from hamron.recording.world import WorldFrame, frame_archetypes
from hamron.recording.writer import TrainRecorder
from hamron.sim.observation import node_trajectory


def _frame(world, state=None, **kw):
    sim, st, obs, _ = world
    return WorldFrame.from_state(sim, st if state is None else state, 0, obs.lidar[0], nodes=obs.nodes[0], mask=obs.mask[0], **kw)


def test_predictions_start_at_the_seen_entity_and_follow_its_velocity(world):
    sim, st, obs, _ = world
    f = _frame(world)
    kind, index = sim.node_table
    mask, active = obs.mask[0], st.robot_active[0]
    seen = [(i, n) for i in range(sim.R) for n in range(1, sim.N) if mask[i, n] and active[i]]
    assert len(seen) > 0 and f.predictions.shape == (len(seen), sim.cfg.detection.horizon + 1, 2)
    for (i, n), line, r, k in zip(seen, f.predictions, f.prediction_robot, f.prediction_kind, strict=True):
        assert r == i and k == kind[i, n]
        # The observed position, back in the world frame, is where the entity is.
        where = st.robot_pos[0, index[i, n]] if kind[i, n] == 1 else st.human_pos[0, index[i, n]]
        np.testing.assert_allclose(line[0], where, atol=1e-5)
        # Constant-velocity prediction: equal steps along one direction, in any frame.
        steps = np.diff(line, axis=0)
        np.testing.assert_allclose(steps, np.broadcast_to(steps[0], steps.shape), atol=1e-5)
    # Some entity moves (the humans walk): its prediction is not a point.
    assert np.abs(np.diff(f.predictions, axis=1)).max() > 0.01
    # In the observer's frame the polyline is the observation's node trajectory.
    i, n = seen[0]
    c, s = np.cos(st.robot_yaw[0, i]), np.sin(st.robot_yaw[0, i])
    local = (f.predictions[0] - st.robot_pos[0, i]) @ np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(local, node_trajectory(obs.nodes[0])[i, n], atol=1e-5)


def test_inactive_robot_neither_predicts_nor_is_predicted(world):
    sim, st, obs, _ = world
    kind, index = sim.node_table
    seen = [(i, index[i, n]) for i in range(sim.R) for n in range(1, sim.N) if kind[i, n] == 1 and obs.mask[0][i, n]]
    assert seen, "the fixture's world should have a robot that another robot sees"
    gone = int(seen[0][1])
    st2 = st.copy()
    st2.robot_active[0, gone] = False  # it left the world after the observation was made
    f = _frame(world, state=st2)
    expected = sum(
        1 for i in range(sim.R) for n in range(1, sim.N)
        if i != gone and obs.mask[0][i, n] and st.robot_active[0, i] and not (kind[i, n] == 1 and index[i, n] == gone)
    )  # fmt: skip
    assert gone not in f.prediction_robot and len(f.predictions) == expected > 0
    assert not any(np.allclose(line[0], st.robot_pos[0, gone], atol=1e-6) for line in f.predictions)
    assert len(_frame(world).predictions) > expected  # with it in the world, its own and the one of it are drawn


def test_no_nodes_no_predictions_and_bad_shapes_are_refused(world):
    sim, st, obs, _ = world
    f = WorldFrame.from_state(sim, st, 0, obs.lidar[0])
    assert len(f.predictions) == 0
    assert len(frame_archetypes(f)["predictions"].strips.as_arrow_array()) == 0
    with pytest.raises(ValueError, match="nodes and mask"):
        WorldFrame.from_state(sim, st, 0, obs.lidar[0], nodes=obs.nodes[0])
    with pytest.raises(ValueError, match="nodes: expected shape"):
        WorldFrame.from_state(sim, st, 0, obs.lidar[0], nodes=obs.nodes[0][:, :-1], mask=obs.mask[0])
    with pytest.raises(ValueError, match="mask: expected shape"):
        WorldFrame.from_state(sim, st, 0, obs.lidar[0], nodes=obs.nodes[0], mask=obs.mask[0][:1])


def test_float_keep_with_nan_keeps_nothing_for_that_robot(world):
    # The sandbox keeps NaN for robots without a learned filter: no attention edge from them.
    sim, st, obs, _ = world
    keep = obs.mask[0].astype(np.float32)
    keep[1] = np.nan
    f = WorldFrame.from_state(sim, st, 0, obs.lidar[0], None, keep)
    assert len(f.edges) > 0 and 1 not in f.edge_robot


def test_predictions_are_drawn_in_the_recording(tmp_path, world):
    f = _frame(world)
    arch = frame_archetypes(f)["predictions"]
    assert isinstance(arch, rr.LineStrips2D) and len(arch.strips.as_arrow_array()) == len(f.predictions)
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        rec.log_world(0.0, f, step=8)
    assert "eval/step_00000008/predictions" in entity_paths(path)


def test_training_evaluation_draws_predictions(tmp_path):
    """``Trainer.record_evaluation`` passes the observation's nodes: its episodes carry predictions."""
    from rerun.chunk import RrdReader

    from hamron.train.config import TrainConfig
    from hamron.train.ppo import Trainer
    from tests.helpers import make_scenario

    scenario = make_scenario(
        robots=[((-4.0, -4.0), (4.0, 4.0)), ((4.0, -4.0), (-4.0, 4.0))], humans=[((-2.0, 0.0), (2.0, 0.0))], max_steps=4
    )
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        cfg = TrainConfig(num_envs=1, rollout_steps=4, chunk_len=2, num_minibatches=1, update_epochs=1, total_steps=8, seed=0)
        Trainer(cfg, tmp_path / "run", scenario=scenario, recorder=rec).record_evaluation()
    chunks = [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/eval/step_00000000/predictions"]
    strips = [s for c in chunks for s in c.to_record_batch().column("LineStrips2D:strips").to_pylist()]
    assert len(strips) > 0 and max(len(s) for s in strips) > 0  # the robots see each other and the human


def test_global_waypoints_draw_each_active_robots_path_and_waypoint(tmp_path):
    """With the planner on, the frame holds every active robot's planned path and waypoint and
    the recording draws them (``paths``, ``waypoints``); without it, neither entity is logged.
    Zero-length wall rows (a layout's padding) are not drawn."""
    from hamron.recording.world import static_archetypes
    from hamron.sim.planner import MAX_PATH_POINTS
    from hamron.sim.scenario import load_scenario
    from hamron.sim.simulator import Simulator

    doorway = load_scenario("doorway")
    sim = Simulator(doorway.with_planner(doorway.sim.planner.model_copy(update={"enabled": True})), 1)
    st, obs = sim.reset(np.random.default_rng(0))
    st.robot_active[0, 1] = False  # robot 1 left the world: no path of its own
    f = WorldFrame.from_state(sim, st, 0, obs.lidar[0])
    keep = np.array([0, 2])
    assert f.planned and f.paths.shape == (2, MAX_PATH_POINTS, 2)
    np.testing.assert_array_equal(f.paths, st.plans.path[0, keep])
    np.testing.assert_array_equal(f.waypoints, st.plans.waypoint[0, keep])
    arch = frame_archetypes(f)
    assert len(arch["paths"].strips.as_arrow_array()) == 2 and len(arch["waypoints"].positions.as_arrow_array()) == 2
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        rec.log_world(0.0, f, step=8)
    assert {"eval/step_00000008/paths", "eval/step_00000008/waypoints"} <= set(entity_paths(path))
    plain = Simulator(doorway, 1)
    st2, obs2 = plain.reset(np.random.default_rng(0))
    f2 = WorldFrame.from_state(plain, st2, 0, obs2.lidar[0])
    assert not f2.planned and "paths" not in frame_archetypes(f2) and "waypoints" not in frame_archetypes(f2)
    # A padding row far outside the arena is left out of the walls drawn.
    W = len(f2.walls)
    f2.walls = np.concatenate([f2.walls, [[1e6, 1e6, 1e6, 1e6]]])
    assert len(static_archetypes(f2)["walls"].strips.as_arrow_array()) == W
