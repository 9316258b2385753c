"""Every recording carries its blueprint in the written file: ``train.rrd`` after the part-file
folding and after a resumed session (a plain ``LazyChunkStream.merge(...).write_rrd`` drops it),
and the sandbox's recordings."""

from __future__ import annotations

import subprocess

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from hamron.recording.blueprint import MAX_EPISODE_VIEWS, training_blueprint
from hamron.recording.layout import eval_prefix
from hamron.recording.reader import read_blueprint, read_scalars
from hamron.recording.viewer import rerun_cli
from hamron.recording.world import WorldFrame
from hamron.recording.writer import TrainRecorder


def _frame(world):
    sim, st, obs, _ = world
    return WorldFrame.from_state(sim, st, 0, obs.lidar[0], nodes=obs.nodes[0], mask=obs.mask[0])


def _origins(bp, kind):
    return {v["origin"] for v in bp["views"] if v["kind"] == kind}


def test_train_rrd_carries_its_blueprint_after_folds_and_a_resume(tmp_path, world):
    path = tmp_path / "run" / "train.rrd"
    f = _frame(world)
    with TrainRecorder(path, "rid", resume=False) as rec:
        for s in range(5):
            rec.log_scalars(s, {"charts/success_rate": s / 10, "losses/policy_loss": -s, "losses/extra_term": 1.0})
        for k in range(3):
            rec.log_world(k * 0.25, f, step=40)
    first = read_blueprint(path)
    assert first is not None and first["application_id"] == "hamron-train" and first["timeline"] == "step"
    assert {"Training", "Losses", "Episodes"} <= set(first["containers"])
    assert _origins(first, "2D") == {"/eval/step_00000040"}
    names = {v["name"] for v in first["views"] if v["kind"] == "TimeSeries"}
    plots = {"Success rate", "Collision rate", "Timeout rate", "Episodic return", "SPS (robot-steps/s)"}
    assert plots | {"policy_loss", "extra_term"} <= names  # the trainer's losses, and one it may add later

    with TrainRecorder(path, "rid", resume=True, scalar_push_s=0.0) as rec:  # a second session, two folds
        for s in range(5, 8):
            rec.log_scalars(s, {"charts/success_rate": s / 10})
        rec.flush()
        rec.log_world(0.0, f, step=80)
        rec.log_scalars(8, {"charts/success_rate": 0.8})
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1  # one, not one per session
    bp = read_blueprint(path)
    assert _origins(bp, "2D") == {f"/{eval_prefix(40)}", f"/{eval_prefix(80)}"}
    assert {v["name"] for v in bp["views"] if v["origin"] == f"/{eval_prefix(80)}"} == {"step 80"}
    # The rewrite kept the data: every scalar once, in order, statics still static.
    assert read_scalars(path)["charts/success_rate"] == [(s, s / 10) for s in range(9)]
    walls = [c for c in reader.stream().to_chunks() if c.entity_path == f"/{eval_prefix(40)}/walls"]
    assert walls and all(c.is_static for c in walls)
    res = subprocess.run([str(rerun_cli()), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_only_the_newest_episodes_get_a_view(tmp_path):
    steps = [10 * k for k in range(MAX_EPISODE_VIEWS + 3)]
    paths = [f"{eval_prefix(s)}/robots" for s in steps] + [f"{eval_prefix(999, episode=2)}/robots", "charts/SPS"]
    out = tmp_path / "bp.rrd"
    rec = rr.RecordingStream("hamron-train", recording_id="rid")
    rr.set_sinks(rr.FileSink(str(out)), recording=rec)
    rec.send_blueprint(training_blueprint(paths))
    rec.log("charts/SPS", rr.Scalars(1.0))
    rec.disconnect()
    bp = read_blueprint(out)
    views = _origins(bp, "2D")
    assert len(views) == MAX_EPISODE_VIEWS
    assert f"/{eval_prefix(999, episode=2)}" in views and f"/{eval_prefix(steps[-1])}" in views
    assert f"/{eval_prefix(steps[0])}" not in views  # the oldest ones are left to the streams panel
    assert "step 999 ep 2" in {v["name"] for v in bp["views"]}


def test_no_episode_yet_gives_one_view_of_eval(tmp_path):
    out = tmp_path / "bp.rrd"
    rec = rr.RecordingStream("hamron-train", recording_id="rid")
    rr.set_sinks(rr.FileSink(str(out)), recording=rec)
    rec.send_blueprint(training_blueprint())
    rec.log("charts/SPS", rr.Scalars(np.float64(1.0)))
    rec.disconnect()
    assert _origins(read_blueprint(out), "2D") == {"/eval"}
