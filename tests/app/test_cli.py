"""``hamron-viz serve`` as a user runs it: a child process, its printed URLs, the API, a clean stop."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import httpx
from hamron_app.cli import build_parser

from .conftest import free_port


def test_parser_defaults():
    args = build_parser().parse_args(["serve"])
    assert (args.scenario, args.host, args.port, args.viser_port, args.policy) == ("paper_default", "127.0.0.1", 8000, 8080, None)
    args = build_parser().parse_args(["serve", "--scenario", "doorway", "--port", "9000", "--viser-port", "9001", "--host", "0.0.0.0"])
    assert (args.scenario, args.port, args.viser_port, args.host) == ("doorway", 9000, 9001, "0.0.0.0")


def test_console_script_is_installed():
    exe = shutil.which("hamron-viz")
    assert exe is not None, "pip install -e . installs the hamron-viz console script"
    out = subprocess.run([exe, "serve", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--viser-port" in out.stdout


def test_unknown_scenario_exits_with_a_message(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hamron_app", "serve", "--scenario", "no_such_scenario", "--port", str(free_port())],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2 and "no_such_scenario" in out.stderr


def test_serve_prints_urls_serves_and_stops(tmp_path):
    port, vport = free_port(), free_port()
    proc = subprocess.Popen(  # from a folder outside the source tree: the default workspace is empty
        [sys.executable, "-u", "-m", "hamron_app", "serve", "--port", str(port), "--viser-port", str(vport)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
        env=os.environ | {"PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any("landing page" in line for line in lines):
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
            lines.append(line)
        text = "".join(lines)
        assert f"http://127.0.0.1:{port}/" in text and f"http://127.0.0.1:{vport}" in text, text
        assert "paper_default" in text and "hamron_paper_default_3r" in text  # the shipped checkpoint
        assert f"workspace:            {tmp_path}" in text
        api = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10)
        s = api.get("/api/state").json()
        assert s["scenario"] == "paper_default" and len(s["robots"]) == 3
        assert "hamron sandbox" in api.get("/").text
        assert httpx.get(f"http://127.0.0.1:{vport}/", timeout=10).status_code == 200  # the viser client
        api.post("/api/sim/play")
        deadline = time.monotonic() + 30
        while api.get("/api/state").json()["metrics"]["t"] < 2:  # the tick thread plays
            assert time.monotonic() < deadline, "playback did not advance"
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0
