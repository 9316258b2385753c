"""Sandbox episode recordings: the drawing and the reward terms per robot on ``sim_time``, one
subtree per episode, the sandbox blueprint, and a file that appears only complete."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from rerun.chunk import RrdReader

from hamron.recording.episodes import EpisodeRecorder
from hamron.recording.layout import episode_prefix
from hamron.recording.reader import entity_paths, read_blueprint, recording_id_of
from hamron.recording.world import WorldFrame
from hamron.sim.simulator import REWARD_TERMS

DRAWN = ("walls", "obstacles", "humans", "robots", "robots/heading", "goals", "lidar", "attention", "predictions")
TERMS = [t.split("/", 1)[1] for t in REWARD_TERMS]


def _frame(world, state=None):
    sim, st, obs, _ = world
    att = np.random.default_rng(0).random((sim.R, sim.N))
    return WorldFrame.from_state(sim, st if state is None else state, 0, obs.lidar[0], att, obs.mask[0], obs.nodes[0], obs.mask[0])


def _rows(path, entity, column):
    """[(sim_time s, value)] of ``column`` at ``entity``, sorted by time."""
    out = []
    for c in RrdReader(path).stream().to_chunks():
        if c.entity_path != "/" + entity or c.is_static:
            continue
        assert "sim_time" in c.timeline_names and "step" not in c.timeline_names  # no training step here
        rb = c.to_record_batch()
        times = rb.column("sim_time").cast("int64").to_pylist()  # a duration, in ns
        out += [(t / 1e9, v) for t, v in zip(times, rb.column(column).to_pylist(), strict=True)]
    return sorted(out, key=lambda r: r[0])


def test_episodes_drawing_and_reward_terms_on_sim_time(tmp_path, world):
    sim = world[0]
    f = _frame(world)
    path = tmp_path / "recordings" / "demo.rrd"
    rng = np.random.default_rng(1)
    terms = {(e, k): rng.normal(size=(sim.R, len(REWARD_TERMS))) for e in (0, 3) for k in range(1, 4)}
    rec = EpisodeRecorder(path, "demo")
    for e in (0, 3):
        for k in range(4):
            rec.log_frame(e, k * 0.25, f, None if k == 0 else terms[e, k])
    assert rec.frames == 8 and rec.path == path
    assert not path.exists()  # only complete files appear ...
    assert len(list(path.parent.glob(".demo.rrd.*.tmp"))) == 1  # ... written beside it under a temporary name
    rec.close()
    rec.close()  # idempotent
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo.rrd"]
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_frame(0, 0.0, f)

    assert recording_id_of(path) == rec.recording_id
    assert RrdReader(path).recordings()[0].application_id == "hamron-sandbox"
    ents = entity_paths(path)
    for e in (0, 3):
        prefix = episode_prefix(e)
        for name in DRAWN:
            assert f"{prefix}/{name}" in ents
        for j, term in enumerate(TERMS):
            got = _rows(path, f"{prefix}/reward/{term}", "Scalars:scalars")
            assert [t for t, _ in got] == [0.25, 0.5, 0.75]  # none at t = 0
            for (_, values), k in zip(got, range(1, 4), strict=True):
                np.testing.assert_allclose(values, terms[e, k][:, j])  # one value per robot
    robots = _rows(path, f"{episode_prefix(3)}/robots", "Points2D:positions")
    assert [t for t, _ in robots] == [0.0, 0.25, 0.5, 0.75]
    np.testing.assert_allclose(robots[0][1], f.robot_pos, rtol=1e-6)
    strips = _rows(path, f"{episode_prefix(0)}/predictions", "LineStrips2D:strips")
    assert len(strips[0][1]) == len(f.predictions) > 0
    names = [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == f"/{episode_prefix(0)}/reward/collision" and c.is_static]
    assert names[0].to_record_batch().column("SeriesLines:names").to_pylist()[0] == [f"r{i}" for i in range(sim.R)]

    bp = read_blueprint(path)
    assert bp["application_id"] == "hamron-sandbox" and bp["timeline"] == "sim_time"
    assert "Episodes" in bp["containers"]
    views = {(v["kind"], v["origin"]) for v in bp["views"]}
    for e in (0, 3):
        assert ("2D", f"/{episode_prefix(e)}") in views
        assert {("TimeSeries", f"/{episode_prefix(e)}/reward/{t}") for t in TERMS} <= views


def test_edited_obstacles_are_logged_when_they_change(tmp_path, world):
    """The editor moves obstacles mid-episode: the drawing follows on sim_time (not one static value)."""
    f = _frame(world)
    moved = _frame(world)
    moved.obstacles = moved.obstacles + [1.0, 0.0, 0.0]
    path = tmp_path / "edit.rrd"
    with EpisodeRecorder(path, "edit") as rec:
        rec.log_frame(0, 0.0, f)
        rec.log_frame(0, 0.25, f)
        rec.log_frame(0, 0.5, moved)
        rec.log_frame(1, 0.0, moved)
    got = _rows(path, f"{episode_prefix(0)}/obstacles", "Points2D:positions")
    assert [t for t, _ in got] == [0.0, 0.5]
    np.testing.assert_allclose(got[1][1], moved.obstacles[:, :2], rtol=1e-6)
    assert [t for t, _ in _rows(path, f"{episode_prefix(1)}/walls", "LineStrips2D:strips")] == [0.0]


def test_bad_input_is_refused_with_the_field_named(tmp_path, world):
    sim = world[0]
    f = _frame(world)
    with pytest.raises(ValueError, match="path"):
        EpisodeRecorder(tmp_path / "x.txt", "x")
    with pytest.raises(ValueError, match="name"):
        EpisodeRecorder(tmp_path / "x.rrd", " ")
    with EpisodeRecorder(tmp_path / "x.rrd", "x") as rec:
        with pytest.raises(ValueError, match="terms"):
            rec.log_frame(0, 0.25, f, np.zeros((sim.R, 3)))
        with pytest.raises(ValueError, match="episode"):
            rec.log_frame(-1, 0.0, f)
        with pytest.raises(ValueError, match="episode"):
            rec.log_frame(1.5, 0.0, f)
        with pytest.raises(ValueError, match="sim_time"):
            rec.log_frame(0, float("nan"), f)
        assert rec.frames == 0


def test_a_recorder_dropped_without_close_leaves_nothing(tmp_path, world):
    rec = EpisodeRecorder(tmp_path / "lost.rrd", "lost")
    rec.log_frame(0, 0.0, _frame(world))
    del rec
    gc.collect()
    assert list(tmp_path.iterdir()) == []
