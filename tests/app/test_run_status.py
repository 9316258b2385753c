"""How the run manager reads a run's status from its folder (no trainer started): the progress
file says what the run last did, the pid file plus a liveness check whether it still lives."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from hamron_app.runs import LOG_FILE, RUN_FILE, RunConflict, RunManager, UnknownRun, process_alive, process_start_ticks

from hamron.train.progress import PROGRESS_FILE, Progress
from hamron.workspace import TRAINING_FILE


def progress(status: str, pid: int, step: int = 64) -> str:
    return Progress(
        status=status, step=step, total_steps=256, update=1, num_updates=4, sps=100.0, sps_mean=100.0, success_rate=0.5,
        collision_rate=0.25, losses={}, eta_s=1.0, last_checkpoint_step=step, pid=pid, updated_at=0.0,
    ).model_dump_json()  # fmt: skip


def gone_pid() -> tuple[int, int | None]:
    """The pid and start time of a process that has ended (and been reaped)."""
    p = subprocess.Popen(["true"])
    ticks = process_start_ticks(p.pid)
    p.wait()
    return p.pid, ticks


@pytest.fixture
def runs(tmp_path) -> RunManager:
    return RunManager(tmp_path / "runs", tmp_path)


def folder(runs: RunManager, name: str, **files: str):
    d = runs.runs_dir / name
    d.mkdir(parents=True)
    for fname, text in files.items():
        (d / fname).write_text(text)
    return d


def test_a_process_that_died_while_running_is_failed_with_its_log_and_resumable(runs):
    pid, ticks = gone_pid()
    lines = [f"update {k}" for k in range(30)] + ["Killed"]
    folder(runs, "dead", **{PROGRESS_FILE: progress("running", pid), RUN_FILE: json.dumps({"pid": pid, "pgid": pid, "start_ticks": ticks}),
                            LOG_FILE: "\n".join(lines) + "\n", TRAINING_FILE: "x"})  # fmt: skip
    st = runs.status("dead")
    assert st.status == "failed" and not st.alive and st.resumable
    assert st.log_tail[-1] == "Killed" and len(st.log_tail) == 20
    with pytest.raises(RunConflict, match="not running"):
        runs.stop("dead")


def test_a_reused_pid_is_not_the_run(runs):
    # The pid file names our own (live) pid with another start time: a pid reused by another process.
    me = os.getpid()
    folder(runs, "reused", **{PROGRESS_FILE: progress("running", me), RUN_FILE: json.dumps({"pid": me, "pgid": me, "start_ticks": 1})})
    assert process_alive(me) and not process_alive(me, 1)
    st = runs.status("reused")
    assert st.status == "failed" and not st.alive  # so a stop would never signal it
    with pytest.raises(RunConflict):
        runs.stop("reused")


def test_what_the_progress_file_says_when_no_process_runs(runs):
    pid, _ = gone_pid()
    folder(runs, "done", **{PROGRESS_FILE: progress("finished", pid, step=256), TRAINING_FILE: "x"})
    folder(runs, "paused", **{PROGRESS_FILE: progress("stopped", pid), TRAINING_FILE: "x"})
    folder(runs, "copied", **{TRAINING_FILE: "x"})  # a checkpoint and nothing else
    folder(runs, "garbled", **{PROGRESS_FILE: "{not json", RUN_FILE: json.dumps({"pid": pid})})
    (runs.runs_dir / "empty").mkdir()  # not a run
    (runs.runs_dir / "bad name!").mkdir()  # not a run name
    assert runs.names() == ["copied", "done", "garbled", "paused"]
    got = {s.name: (s.status, s.resumable) for s in runs.statuses()}
    assert got == {"done": ("finished", False), "paused": ("stopped", True), "copied": ("stopped", True), "garbled": ("failed", False)}
    with pytest.raises(UnknownRun):
        runs.status("empty")


def test_a_shell_run_is_running_while_its_process_lives(runs):
    me = os.getpid()  # a run started from a shell has no pid file: its pid comes from progress.json
    folder(runs, "shell", **{PROGRESS_FILE: progress("running", me)})
    st = runs.status("shell")
    assert st.status == "running" and st.alive and not st.launched_by_sandbox and not st.resumable
    assert runs.running() == ["shell"]
