"""The training recorder: exact scalar round trip, resume-append, crash salvage, world frames,
live viewing (gRPC receiver, native web viewer server, bad URLs)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import time
import urllib.request
import uuid

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from hamron.ports import free_port, listening
from hamron.recording import viewer as viewer_mod
from hamron.recording.reader import entity_paths, read_scalars, recording_id_of, summarize_recording
from hamron.recording.viewer import rerun_cli, stop_process
from hamron.recording.world import WorldFrame
from hamron.recording.writer import TrainRecorder
from hamron.sim.scenario import load_scenario
from hamron.sim.simulator import Simulator

NAMES = ("charts/success_rate", "losses/policy_loss", "reward/collision")


@pytest.fixture(scope="module")
def first_frame():
    """paper_default just after its reset: (sim, state, obs)."""
    sim = Simulator(load_scenario("paper_default"), 1)
    st, obs = sim.reset(np.random.default_rng(0))
    return sim, st, obs


def _values(step: int) -> dict[str, float]:
    r = np.random.default_rng(step)
    return {n: float(r.normal()) for n in NAMES}


def _chunks(path, entity):
    return [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/" + entity]


# ------------------------------------------------------------------------------ scalars, resume
def test_scalars_round_trip_exactly(tmp_path):
    path = tmp_path / "run" / "train.rrd"
    rid = str(uuid.uuid4())
    with TrainRecorder(path, rid, resume=False) as rec:
        for s in range(10):
            rec.log_scalars(s, _values(s))
    got = read_scalars(path)
    assert set(got) == set(NAMES)
    for n in NAMES:
        assert got[n] == [(s, _values(s)[n]) for s in range(10)]
    assert sorted(os.listdir(path.parent)) == ["train.rrd"]  # no part files left


def test_resume_appends_and_keeps_recording_id(tmp_path):
    path = tmp_path / "run" / "train.rrd"
    rid = str(uuid.uuid4())
    with TrainRecorder(path, rid, resume=False) as rec:
        for s in range(10):
            rec.log_scalars(s, _values(s))
    with TrainRecorder(path, rid, resume=True) as rec:
        for s in range(10, 20):
            rec.log_scalars(s, _values(s))
    got = read_scalars(path)
    for n in NAMES:
        assert got[n] == [(s, _values(s)[n]) for s in range(20)]
    recs = RrdReader(path).recordings()
    assert len(recs) == 1 and recs[0].recording_id == rid and recs[0].application_id == "hamron-train"
    assert recording_id_of(path) == rid
    assert sorted(os.listdir(path.parent)) == ["train.rrd"]
    # The viewer's loader accepts it (a byte-concatenation of two sessions is rejected).
    res = subprocess.run([str(rerun_cli()), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_flush_makes_file_current_and_push_interval(tmp_path):
    path = tmp_path / "train.rrd"
    rec = TrainRecorder(path, "rid", resume=False, scalar_push_s=0.0)  # push on every call
    for s in range(5):
        rec.log_scalars(s, {"a": float(s)})
    rec.flush()
    assert read_scalars(path)["a"] == [(s, float(s)) for s in range(5)]  # readable while open
    rec.flush()  # nothing new: no rotation
    for s in range(5, 8):
        rec.log_scalars(s, {"a": float(s)})
    rec.flush()
    assert [s for s, _ in read_scalars(path)["a"]] == list(range(8))
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_scalars(9, {"a": 1.0})
    assert [s for s, _ in read_scalars(path)["a"]] == list(range(8))


def test_resume_rejects_other_recording_and_new_run_replaces(tmp_path):
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "first", resume=False) as rec:
        rec.log_scalars(0, {"a": 1.0})
    with pytest.raises(ValueError, match="first"):
        TrainRecorder(path, "second", resume=True)
    with TrainRecorder(path, "second", resume=False) as rec:  # a new run starts a new file
        rec.log_scalars(5, {"b": 2.0})
    assert recording_id_of(path) == "second" and read_scalars(path) == {"b": [(5, 2.0)]}


def test_one_writer_per_file(tmp_path):
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False):
        with pytest.raises(RuntimeError, match="another TrainRecorder"):
            TrainRecorder(path, "rid", resume=True)


CRASH = textwrap.dedent(
    """
    import os, sys
    from hamron.recording.writer import TrainRecorder
    rec = TrainRecorder(sys.argv[1], "rid", resume=False)
    for s in range(5):
        rec.log_scalars(s, {"a": float(s), "b": float(s)})
    rec.flush()                      # train.rrd holds steps 0..4
    for s in range(5, 10):
        rec.log_scalars(s, {"a": float(s)})
    rec.flush(fold=False)
    for s in range(5, 10):
        rec.log_scalars(s, {"b": float(s)})
    rec.flush(fold=False)            # the part file holds 5..9, no footer
    os._exit(0)                      # crash: no close()
    """
)


def test_crashed_session_is_salvaged_on_resume(tmp_path, caplog):
    path = tmp_path / "train.rrd"
    subprocess.run([sys.executable, "-c", CRASH, str(path)], check=True, timeout=60, cwd=os.getcwd())
    parts = sorted(tmp_path.glob("train.part-*.rrd"))
    assert len(parts) == 1
    data = parts[0].read_bytes()
    parts[0].write_bytes(data[:-10])  # and its last message cut short
    with caplog.at_level("WARNING", logger="hamron.recording.writer"):
        with TrainRecorder(path, "rid", resume=True) as rec:
            rec.log_scalars(10, {"a": 10.0})
    assert "salvaging" in caplog.text  # the Python reader rejected it; `rerun rrd merge` kept the rest
    got = read_scalars(path)
    assert got["a"] == [(s, float(s)) for s in range(11)]  # flushed + salvaged + new
    assert got["b"] == [(s, float(s)) for s in range(5)]  # only the cut message (b at 5..9) is lost
    assert not list(tmp_path.glob("train.part-*")) and not list(tmp_path.glob("*.salvaged"))


def test_summary_is_json_safe(tmp_path):
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        for s, v in enumerate([3.0, -1.0, float("nan"), 2.0]):
            rec.log_scalars(s * 10, {"charts/x": v})
        rec.log_scalars(50, {"charts/y": float("nan")})
    summ = summarize_recording(path)
    assert summ["recording_id"] == "rid"
    assert summ["scalars"]["charts/x"] == {
        "count": 4,
        "first_step": 0,
        "last_step": 30,
        "last": 2.0,
        "min": -1.0,
        "max": 3.0,
    }
    assert summ["scalars"]["charts/y"]["last"] is None and summ["scalars"]["charts/y"]["min"] is None
    json.dumps(summ, allow_nan=False)


# --------------------------------------------------------------------------------- world frames
def test_world_frame_from_simulator(first_frame):
    sim, st, obs = first_frame
    att = np.random.default_rng(1).random((sim.R, sim.N))
    keep = obs.mask[0].copy()
    f = WorldFrame.from_state(sim, st, 0, obs.lidar[0], att, keep)
    hit = obs.lidar[0] < sim.cfg.lidar.max_range * (1 - 1e-6)
    assert f.lidar_hits.shape == (hit.sum(), 2)
    kind, index = sim.node_table
    expected = [(i, n) for i in range(sim.R) for n in range(1, sim.N) if keep[i, n]]
    assert len(f.edges) == len(expected) > 0
    for (i, n), edge, w, r in zip(expected, f.edges, f.edge_weight, f.edge_robot, strict=True):
        end = st.robot_pos[0, index[i, n]] if kind[i, n] == 1 else st.human_pos[0, index[i, n]]
        np.testing.assert_allclose(edge, [st.robot_pos[0, i], end])
        assert w == att[i, n] and r == i
    # Without attention no edges; keep alone gives weight 1; an inactive robot sends none.
    assert len(WorldFrame.from_state(sim, st, 0, obs.lidar[0]).edges) == 0
    st2 = st.copy()
    st2.robot_active[0, 0] = False
    g = WorldFrame.from_state(sim, st2, 0, obs.lidar[0], None, keep)
    assert (g.edge_weight == 1).all() and 0 not in g.edge_robot
    assert len(g.lidar_hits) == hit[1:].sum()


def test_world_logged_and_read_back(tmp_path, first_frame):
    sim, st, obs = first_frame
    f = WorldFrame.from_state(sim, st, 0, obs.lidar[0], np.full((sim.R, sim.N), 0.5), obs.mask[0])
    path = tmp_path / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        rec.log_scalars(0, {"charts/success_rate": 0.0})
        for k in range(3):
            rec.log_world(k * sim.cfg.dt, f, step=40)
        rec.log_world(0.0, f, step=80, episode=1)
    ents = entity_paths(path)
    for prefix in ("eval/step_00000040", "eval/step_00000080/ep_1"):
        for name in ("walls", "obstacles", "humans", "robots", "robots/heading", "goals", "lidar", "attention"):
            assert f"{prefix}/{name}" in ents
    walls = _chunks(path, "eval/step_00000040/walls")
    assert all(c.is_static for c in walls)
    lidar = _chunks(path, "eval/step_00000040/lidar")
    assert {"sim_time", "step"} <= set(lidar[0].timeline_names)
    rb = lidar[0].to_record_batch()
    assert rb.column("step").to_pylist() == [40, 40, 40]
    assert len(rb.column("Points2D:positions").to_pylist()[0]) == len(f.lidar_hits)
    edges = _chunks(path, "eval/step_00000040/attention")[0].to_record_batch()
    assert len(edges.column("LineStrips2D:strips").to_pylist()[0]) == len(f.edges)
    assert read_scalars(path) == {"charts/success_rate": [(0, 0.0)]}  # worlds are not scalars


# --------------------------------------------------------------------------------- live viewing
def test_connect_bad_url_fails_fast(tmp_path):
    path = tmp_path / "train.rrd"
    t = time.monotonic()
    with pytest.raises(ConnectionError, match="no Rerun viewer"):
        TrainRecorder(path, "rid", resume=False, connect=f"rerun+http://127.0.0.1:{free_port()}/proxy")
    with pytest.raises(ValueError, match="bad viewer URL"):
        TrainRecorder(path, "rid", resume=False, connect="http://127.0.0.1:9876")
    assert time.monotonic() - t < 5
    assert not list(tmp_path.glob("*.rrd"))  # nothing written
    with TrainRecorder(path, "rid", resume=False):  # and the lock was released
        pass


def test_connect_streams_to_running_receiver(tmp_path):
    port = free_port()
    live = tmp_path / "live.rrd"
    proc = subprocess.Popen(
        [str(rerun_cli()), "--bind", "127.0.0.1", "--port", str(port), "--save", str(live)],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 15
        while not listening("127.0.0.1", port):
            assert proc.poll() is None and time.monotonic() < deadline, "receiver did not start"
            time.sleep(0.05)
        path = tmp_path / "train.rrd"
        with TrainRecorder(path, "live-rid", resume=False, connect=f"rerun+http://127.0.0.1:{port}/proxy") as rec:
            for s in range(5):
                rec.log_scalars(s, {"charts/x": float(s)})
        got = None
        while time.monotonic() < deadline:
            try:
                got = read_scalars(live)
                if got.get("charts/x", []) and len(got["charts/x"]) == 5:
                    break
            except Exception:
                pass
            time.sleep(0.1)
        assert got is not None and got["charts/x"] == [(s, float(s)) for s in range(5)]
        assert recording_id_of(live) == "live-rid"
        assert RrdReader(live).blueprints()  # the live viewer gets the layout too
        assert read_scalars(path)["charts/x"] == got["charts/x"]  # the file has it too
    finally:
        stop_process(proc)


def test_serve_web_starts_and_stops_native_viewer(tmp_path, capsys):
    path = tmp_path / "train.rrd"
    rec = TrainRecorder(path, "rid", resume=False, serve_web=True, web_port=0, grpc_port=0)
    server, home = rec.viewer.process, rec.viewer.home.dir
    assert server is not None and server.poll() is None
    assert rec.web_url in capsys.readouterr().out
    assert rec.web_url.startswith("http://127.0.0.1:") and "rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in rec.web_url
    with urllib.request.urlopen(rec.web_url.split("?")[0], timeout=5) as resp:
        assert resp.status == 200 and b"html" in resp.read(2000).lower()
    rec.log_scalars(0, {"charts/x": 1.0})
    rec.close()
    assert server.poll() is not None  # stopped by its pid
    assert not home.exists()  # the private config/data home is gone
    assert read_scalars(path) == {"charts/x": [(0, 1.0)]}


def test_the_web_viewer_retries_on_fresh_ports_when_a_picked_one_is_taken(monkeypatch):
    """A port picked free may be taken before the server binds it: the start is tried again on
    new ones. A port the caller names is not replaced."""
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    busy = taken.getsockname()[1]
    picks = iter([busy, free_port(), free_port(), free_port()])  # the first pick is already taken
    monkeypatch.setattr(viewer_mod, "free_port", lambda: next(picks))
    try:
        v = viewer_mod.WebViewer()
        try:
            assert v.running and v.web_port != busy and v.grpc_port not in (busy, v.web_port)
            assert listening("127.0.0.1", v.web_port) and listening("127.0.0.1", v.grpc_port)
        finally:
            v.stop()
        with pytest.raises(RuntimeError, match=f"port {busy} .* is in use"):
            viewer_mod.WebViewer(web_port=busy, grpc_port=free_port())
    finally:
        taken.close()


def test_rerun_version_pinned():
    assert rr.__version__.startswith("0.41.")
