"""The sandbox's Record toggle: ``recordings/NAME.rrd`` holds every frame shown, drawn as
training's evaluation episodes are, with the reward terms and a blueprint; the file appears only
when the recording stops; bad requests are refused by field."""

from __future__ import annotations

from hamron.recording.layout import episode_prefix
from hamron.recording.reader import entity_paths, read_blueprint


def test_a_recording_holds_the_frames_shown_and_appears_when_stopped(make_client, workspace, checkpoint_dir):
    c = make_client(policy="hamron_tiny")
    r = c.post("/api/recording/start", json={"name": "demo"})
    assert r.status_code == 201 and r.json()["recording"] == "demo"
    path = workspace / "recordings" / "demo.rrd"
    c.post("/api/sim/step", json={"steps": 20})
    c.post("/api/sim/settings", json={"selected": 1})  # the same world redrawn: no new frame
    c.post("/api/sim/reset", json={"seed": 3})  # a new episode
    c.post("/api/sim/step", json={"steps": 5})
    assert not path.exists()  # written under a temporary name until it stops
    assert c.get("/api/recording").json()["frames"] == 1 + 20 + 1 + 5
    assert c.post("/api/recording/start", json={"name": "other"}).status_code == 409  # one at a time
    stopped = c.post("/api/recording/stop").json()
    assert stopped == {"recording": None, "path": str(path), "frames": 27}
    assert path.is_file() and c.get("/api/recording").json()["recording"] is None

    paths = entity_paths(path)
    first, second = episode_prefix(1), episode_prefix(2)
    for entity in ("walls", "obstacles", "humans", "robots", "goals", "lidar", "predictions", "attention"):
        assert f"{first}/{entity}" in paths, (entity, sorted(paths)[:30])
    assert any(p.startswith(f"{first}/reward/") for p in paths) and any(p.startswith(second) for p in paths)
    assert read_blueprint(path) is not None
    listed = {e["name"] for e in c.get("/api/recordings").json()}
    assert "recordings/demo.rrd" in listed
    # The name is taken now; a bad name is refused by field; stopping twice is a 409.
    assert c.post("/api/recording/start", json={"name": "demo"}).status_code == 409
    bad = c.post("/api/recording/start", json={"name": "../out"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "name"]
    assert c.post("/api/recording/stop").status_code == 409


def test_the_record_toggle_and_a_sandbox_stop_finish_the_file(make_client, workspace):
    c = make_client()
    gui = c.app.state.gui
    gui.start_recording("toggled")
    c.post("/api/sim/step", json={"steps": 3})
    assert "toggled.rrd" in gui.record_md.content
    gui.stop_recording()
    assert (workspace / "recordings" / "toggled.rrd").is_file() and "4 frames" in gui.record_md.content
    # A recording still running when the sandbox stops is finished, not lost.
    assert c.post("/api/recording/start", json={"name": "at_exit"}).status_code == 201
    c.__exit__(None, None, None)
    assert (workspace / "recordings" / "at_exit.rrd").is_file()


def test_a_listed_recording_opens_in_the_local_viewer_and_only_a_listed_one(make_client, workspace):
    from urllib.parse import parse_qs, urlparse

    import httpx

    c = make_client()
    c.post("/api/recording/start", json={"name": "to_open"})
    c.post("/api/sim/step", json={"steps": 2})
    c.post("/api/recording/stop")
    r = c.post("/api/recordings/recordings/to_open.rrd/open")
    assert r.status_code == 200, r.text
    url = r.json()["url"]
    assert url.startswith("http://127.0.0.1:") and "to_open.rrd" in url
    page = httpx.get(url, timeout=30)
    assert page.status_code == 200  # the viewer's page; it fetches the file from the URL in ?url=
    file_url = parse_qs(urlparse(url).query)["url"][0]
    served = httpx.get(file_url, timeout=30)
    assert served.status_code == 200 and served.content == (workspace / "recordings" / "to_open.rrd").read_bytes()
    # Only names the listing gives are opened (a client normalises a literal '..'; an encoded one reaches the server).
    for name in ("recordings/missing.rrd", "..%2F..%2Fetc%2Fpasswd", "recordings/%2E%2E/recordings/to_open.rrd", "to_open.rrd"):
        assert c.post(f"/api/recordings/{name}/open").status_code == 404, name
