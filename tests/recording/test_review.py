"""Recording review: the ViewerHub's one viewer process and its file server (the URL answers,
CORS for the viewer's origin, bounds, restart, stop on close and at interpreter exit), and
``hamron-viz review``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import urllib.error
import urllib.request
from urllib.parse import parse_qs, urlparse

import pytest
from hamron_app.cli import main as viz_main

from hamron.ports import free_port, listening
from hamron.recording.review import ViewerHub
from hamron.recording.writer import TrainRecorder


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "run" / "train.rrd"
    with TrainRecorder(path, "rid", resume=False) as rec:
        for s in range(3):
            rec.log_scalars(s, {"charts/success_rate": s / 3})
    return path


def _file_url(viewer_url: str) -> str:
    return parse_qs(urlparse(viewer_url).query)["url"][0]


def _get(url: str, method: str = "GET", headers: dict | None = None):
    req = urllib.request.Request(url, method=method, headers=headers or {})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return resp.status, dict(resp.headers), resp.read()


def _status(url: str, **kw) -> int:
    try:
        return _get(url, **kw)[0]
    except urllib.error.HTTPError as e:
        return e.code


def test_hub_serves_a_recording_and_stops_on_close(recording):
    hub = ViewerHub()
    assert hub.processes == []  # nothing started until used
    try:
        url = hub.open(recording)
        viewer = hub.live()
        assert url.startswith(viewer.origin + "/?url=") and viewer.origin.startswith("http://127.0.0.1:")
        status, _, page = _get(viewer.origin + "/")
        assert status == 200 and b"html" in page[:2000].lower()
        file_url = _file_url(url)
        assert file_url.startswith("http://127.0.0.1:") and file_url.endswith("/train.rrd")
        status, headers, body = _get(file_url)
        assert status == 200 and body == recording.read_bytes()
        assert headers["Access-Control-Allow-Origin"] == viewer.origin  # the viewer page may fetch it, others not
        assert _get(file_url, method="HEAD")[1]["Content-Length"] == str(len(body))
        assert _status(file_url.rsplit("/", 2)[0] + "/nope/train.rrd") == 404
        assert _status(file_url, headers={"Host": "evil.example:80"}) == 403  # DNS rebinding
        assert hub.open(recording) == url  # the same file keeps its URL
        assert hub.live() is viewer and len(hub.processes) == 1  # one process for live and review
        proc = hub.processes[0]
    finally:
        hub.close()
    assert proc.poll() is not None
    assert not listening("127.0.0.1", viewer.web_port) and not listening("127.0.0.1", urlparse(file_url).port)
    hub.close()  # idempotent


def test_hub_refuses_what_is_not_a_recording(tmp_path):
    hub = ViewerHub()
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        hub.open(tmp_path / "missing.rrd")
    with pytest.raises(ValueError, match="not a Rerun recording"):
        hub.open(tmp_path / "notes.txt")
    assert hub.processes == []
    with pytest.raises(ValueError, match="web_port"):
        ViewerHub(web_port=70000)


def test_hub_bounds_its_files_and_restarts_a_dead_viewer(tmp_path, recording):
    copies = []
    for k in range(3):
        p = tmp_path / f"r{k}.rrd"
        p.write_bytes(recording.read_bytes())
        copies.append(p)
    with ViewerHub(max_files=2) as hub:
        urls = [hub.open(p) for p in copies]
        assert len(set(urls)) == 3 and len(hub.processes) == 1
        assert _status(_file_url(urls[0])) == 404  # the oldest was forgotten
        assert _status(_file_url(urls[2])) == 200
        first = hub.live()
        first.process.kill()
        first.process.wait(10)
        again = hub.live()
        assert again is not first and again.running and len(hub.processes) == 1
        url = hub.open(copies[2])
        assert url.startswith(again.origin) and _status(_file_url(url)) == 200


EXIT_WITHOUT_CLOSE = textwrap.dedent(
    """
    import sys
    from hamron.recording.review import ViewerHub
    hub = ViewerHub()
    hub.open(sys.argv[1])
    print(hub.processes[0].pid, hub.live().web_port, flush=True)
    """
)


def test_viewer_stops_when_the_interpreter_exits(recording):
    out = subprocess.run([sys.executable, "-c", EXIT_WITHOUT_CLOSE, str(recording)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    pid, port = map(int, out.stdout.split())
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid) and not listening("127.0.0.1", port)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_review_cli_refuses_a_missing_or_foreign_file(tmp_path, capsys):
    assert viz_main(["review", str(tmp_path / "missing.rrd")]) == 2
    assert "missing.rrd does not exist" in capsys.readouterr().err
    (tmp_path / "a.json").write_text("{}")
    assert viz_main(["review", str(tmp_path / "a.json")]) == 2
    assert "not a Rerun recording" in capsys.readouterr().err


def test_review_cli_serves_until_sigterm(recording):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "hamron_app", "review", str(recording), "--web-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "hamron-viz review exited early"
            if line.strip().startswith(f"http://127.0.0.1:{port}/?url="):
                url = line.strip()
        assert url is not None
        assert _get(_file_url(url))[2] == recording.read_bytes()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        assert not listening("127.0.0.1", port)  # its viewer stopped with it
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
