"""Training runs from the sandbox's API: real ``hamron train`` child processes on tiny budgets.

A run goes running -> finished with its progress file advancing and its checkpoint appearing; a
second concurrent start is refused; stop (SIGTERM) and resume through the API; a run outlives
the sandbox that started it, and one killed with SIGKILL shows failed (and resumable) after a
restart. Every child is stopped at the end of its test."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time

import pytest

from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, read_checkpoint

TINY = {
    "scenario": "open_crossing", "robots": 2, "num_envs": 2, "rollout_steps": 16, "chunk_len": 8,
    "num_minibatches": 2, "update_epochs": 1, "checkpoint_every": 1, "eval_every": 1000,
}  # fmt: skip
UPDATE = 2 * 2 * 16  # robot-steps per update of TINY
START_S = 120.0  # a child imports torch and compiles the simulator's kernels (cached after the first)


@pytest.fixture
def runs_client(make_client, workspace):
    """The app with its run manager; every run still alive at the end is killed."""
    clients = []

    def make(**kw):
        kw.setdefault("scenario", "open_crossing")
        kw.setdefault("live_viewer", False)  # the first test streams to a real one
        c = make_client(**kw)
        clients.append(c)
        return c

    yield make
    for c in clients:
        for st in c.app.state.runs.statuses():
            if st.alive and st.pid:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(st.pid, signal.SIGKILL)


def wait_for(client, name: str, until, timeout: float = START_S) -> dict:
    """GET /api/runs/NAME until ``until(entry)`` holds; the last entry."""
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/api/runs/{name}")
        assert r.status_code == 200, r.text
        entry = r.json()
        if until(entry) or time.monotonic() > deadline:
            assert until(entry), json.dumps(entry, indent=1)[:3000] + "\n" + tail(client, name)
            return entry
        time.sleep(0.2)


def tail(client, name: str) -> str:
    path = client.app.state.runs.run_dir(name) / "train.log"
    return path.read_text()[-3000:] if path.is_file() else "(no log)"


def test_a_run_goes_from_running_to_finished_and_a_second_start_is_refused(runs_client, workspace):
    c = runs_client(live_viewer=True)
    said: list[tuple[str, str]] = []  # what the sandbox told the user (why a live viewer did not start)
    c.app.state.sandbox.on_message(lambda level, text: said.append((level, text)))
    r = c.post("/api/runs", json={"name": "first", "steps": 4 * UPDATE, **TINY})
    assert r.status_code == 201, r.text
    assert r.json()["status"] == "running" and r.json()["launched_by_sandbox"]
    # One run at a time (--max-runs 1): the refusal names the busy run; a taken name is refused too.
    busy = c.post("/api/runs", json={"name": "second", "steps": UPDATE, **TINY})
    assert busy.status_code == 409 and "first" in busy.json()["detail"]
    taken = c.post("/api/runs", json={"name": "first", "steps": UPDATE, **TINY})
    assert taken.status_code == 409 and "resume" in taken.json()["detail"]
    assert not (workspace / "runs" / "second").exists()

    steps = []
    done = wait_for(c, "first", lambda e: (steps.append(e["step"]), e["status"] != "running")[1])
    assert done["status"] == "finished", tail(c, "first")
    seen = [s for s in steps if s is not None]
    assert seen == sorted(seen) and done["step"] == 4 * UPDATE == done["total_steps"]
    assert done["last_checkpoint_step"] == 4 * UPDATE and done["policy"] == "run:first" and not done["resumable"]
    assert done["exit_code"] == 0 and done["success_rate"] is not None and done["history"]
    run = workspace / "runs" / "first"
    assert read_checkpoint(run / TRAINING_FILE)["progress"]["global_step"] == 4 * UPDATE
    assert (run / POLICY_FILE).is_file() and (run / "train.log").is_file()
    assert json.loads((run / "train_config.json").read_text())["num_envs"] == 2
    record = json.loads((run / "run.json").read_text())
    assert record["pid"] == done["pid"] and "--nice" in record["command"]
    # It streamed to the sandbox's live Rerun viewer (loopback), which the entry links to.
    viewer = c.app.state.viewers.live()
    assert "--rerun-connect" in record["command"], said
    assert record["command"][record["command"].index("--rerun-connect") + 1] == viewer.grpc_url
    assert done["viewer_url"] == viewer.web_url and viewer.web_url.startswith("http://127.0.0.1:")
    assert [e["name"] for e in c.get("/api/runs").json()] == ["first"]
    # Now the slot is free again.
    again = c.post("/api/runs", json={"name": "second", "steps": UPDATE, **TINY})
    assert again.status_code == 201, again.text
    assert wait_for(c, "second", lambda e: e["status"] != "running")["status"] == "finished"


def test_stop_and_resume_through_the_api(runs_client, workspace):
    c = runs_client()
    assert c.post("/api/runs", json={"name": "long", "steps": 10_000 * UPDATE, **TINY}).status_code == 201
    wait_for(c, "long", lambda e: (e["last_checkpoint_step"] or 0) >= 2 * UPDATE)
    stop = c.post("/api/runs/long/stop")
    assert stop.status_code == 200 and stop.json()["stop_requested"]
    stopped = wait_for(c, "long", lambda e: e["status"] != "running", timeout=60)
    assert stopped["status"] == "stopped" and stopped["resumable"] and stopped["exit_code"] == 0
    at = stopped["step"]
    assert read_checkpoint(workspace / "runs" / "long" / TRAINING_FILE)["progress"]["global_step"] == at
    assert c.post("/api/runs/long/stop").status_code == 409  # not running

    # A resumed run keeps its training settings: a changed seed is refused by name, before starting.
    refused = c.post("/api/runs", json={"name": "long", "resume": True, "seed": 7})
    assert refused.status_code == 422 and "seed" in json.dumps(refused.json())
    r = c.post("/api/runs/long/resume", json={"steps": at + 2 * UPDATE})
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "running"
    assert c.post("/api/runs/long/resume").status_code == 409  # already running
    done = wait_for(c, "long", lambda e: e["status"] != "running")
    assert done["status"] == "finished" and done["step"] == at + 2 * UPDATE, tail(c, "long")
    log = (workspace / "runs" / "long" / "train.log").read_text()
    assert "resuming" in log and log.count("by the sandbox") == 2


def test_a_run_outlives_the_sandbox_and_a_killed_one_shows_failed(runs_client, workspace):
    first = runs_client()
    assert first.post("/api/runs", json={"name": "orphan", "steps": 10_000 * UPDATE, **TINY}).status_code == 201
    entry = wait_for(first, "orphan", lambda e: (e["last_checkpoint_step"] or 0) >= UPDATE)
    pid = entry["pid"]
    first.__exit__(None, None, None)  # the sandbox stops; the run goes on

    second = runs_client()
    alive = second.get("/api/runs/orphan").json()
    assert alive["status"] == "running" and alive["pid"] == pid
    later = wait_for(second, "orphan", lambda e: e["step"] > alive["step"], timeout=60)
    assert later["status"] == "running"
    # The restarted sandbox refuses a second run while the orphan trains, then sees it die.
    assert second.post("/api/runs", json={"name": "other", "steps": UPDATE, **TINY}).status_code == 409
    os.killpg(pid, signal.SIGKILL)
    time.sleep(0.5)
    third = runs_client()  # a restart after the crash
    dead = third.get("/api/runs/orphan").json()
    assert dead["status"] == "failed" and dead["resumable"] and dead["log_tail"], dead
    assert any("training open_crossing" in line for line in (workspace / "runs" / "orphan" / "train.log").read_text().splitlines())
    resumed = third.post("/api/runs/orphan/resume", json={"steps": dead["last_checkpoint_step"] + UPDATE})
    assert resumed.status_code == 200, resumed.text
    assert wait_for(third, "orphan", lambda e: e["status"] != "running")["status"] == "finished", tail(third, "orphan")


def test_run_requests_are_checked_before_anything_starts(runs_client, workspace):
    c = runs_client()
    cases = {
        "unknown field": ({"name": "a", "learning_rat": 0.1}, "learning_rat"),
        "bad name": ({"name": "../escape"}, "name"),
        "unknown scenario": ({"name": "a", "scenario": "nowhere"}, "nowhere"),
        "out of range": ({"name": "a", "num_envs": 0}, "num_envs"),
        "not finite": ({"name": "a", "learning_rate": "NaN"}, "learning_rate"),
    }
    for what, (body, word) in cases.items():
        r = c.post("/api/runs", json=body)
        assert r.status_code == 422, (what, r.text)
        assert word in json.dumps(r.json()), (what, r.text)
    assert not (workspace / "runs").exists() or not any((workspace / "runs").iterdir())
    assert c.get("/api/runs/nothing").status_code == 404
    assert c.post("/api/runs/nothing/stop").status_code == 404
    assert c.post("/api/runs/nothing/resume").status_code == 404
    assert c.post("/api/runs", json={"name": "nothing", "resume": True}).status_code == 404


def test_a_run_trains_the_live_scene(runs_client, workspace):
    from .conftest import small_scenario

    c = runs_client(scenario=small_scenario("edited", robots=2, humans=2))
    r = c.post("/api/runs", json={"name": "live_run", **{k: v for k, v in TINY.items() if k not in ("scenario", "robots")}, "steps": UPDATE})
    assert r.status_code == 201, r.text
    assert r.json()["robots"] == 2 and r.json()["scenario"].endswith("scenario.json")
    done = wait_for(c, "live_run", lambda e: e["status"] != "running")
    assert done["status"] == "finished", tail(c, "live_run")
    saved = json.loads((workspace / "runs" / "live_run" / "scenario.json").read_text())
    assert saved["name"] == "edited" and len(saved["robots"]["fixed"]) == 2
    assert read_checkpoint(workspace / "runs" / "live_run" / POLICY_FILE)["scenario"]["name"] == "edited"


def test_the_train_tab_starts_follows_and_watches_a_run(runs_client, workspace):
    c = runs_client()
    panel = c.app.state.gui.train
    panel.steps.value = "nonsense"
    assert panel.start() is None and not c.get("/api/runs").json()  # refused, nothing started
    panel.steps.value = str(2 * UPDATE)
    panel.robots.value = 2
    panel.name.value = "from_gui"
    # The tab trains the live scene with the default TrainConfig: one update of 64 environments.
    st = panel.start()
    assert st is not None and st.name == "from_gui" and st.status == "running"
    assert panel.run.value == "from_gui" and "from_gui" in panel.status.content
    done = wait_for(c, "from_gui", lambda e: e["status"] != "running", timeout=600)
    assert done["status"] == "finished", tail(c, "from_gui")
    panel.refresh()
    assert "finished" in panel.status.content and "run:from_gui" in panel.status.content
    panel.watch()
    assert {r["policy"] for r in c.get("/api/state").json()["robots"]} == {"run:from_gui"}


def test_a_robot_on_run_name_follows_the_checkpoints_of_a_training_run(runs_client, workspace):
    import numpy as np

    c = runs_client()
    sb = c.app.state.sandbox
    assert c.post("/api/runs", json={"name": "live", "steps": 10_000 * UPDATE, **TINY}).status_code == 201
    wait_for(c, "live", lambda e: e["policy"] == "run:live")
    assert "run:live" in c.get("/api/policies").json()["policies"]
    assert c.post("/api/policy", json={"robot": 0, "policy": "run:live"}).status_code == 200
    assert c.post("/api/sim/settings", json={"reload": "now"}).json()["reload"] == "now"
    first_step = c.get("/api/state").json()["robots"][0]["policy_step"]
    first_actions = sb.actions[0].copy()
    # The trainer writes a new policy.pt at each checkpoint; the sandbox takes it at its next check.
    wait_for(c, "live", lambda e: e["last_checkpoint_step"] >= first_step + 3 * UPDATE, timeout=60)
    sb.check_runs()  # what the tick thread does about once a second
    robot = c.get("/api/state").json()["robots"][0]
    assert robot["policy"] == "run:live" and robot["policy_step"] > first_step
    assert not np.allclose(sb.actions[0], first_actions)  # same state shown, new weights
    c.post("/api/runs/live/stop")
    assert wait_for(c, "live", lambda e: e["status"] != "running", timeout=60)["status"] == "stopped"
