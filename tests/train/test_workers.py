"""Data-parallel training (``TrainConfig.workers``): the processes stay in step (equal weights,
checked at every checkpoint), a 2-worker run stopped and resumed ends bit-identical to an
uninterrupted one, the statistics merge over the workers, a stop signal to the process group
ends every process with a checkpoint, and a worker killed mid-run fails the run at once (no
hang) and leaves a checkpoint that resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from pydantic import ValidationError

from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, read_checkpoint
from hamron.train.config import TrainConfig
from hamron.train.ppo import SNAPSHOT_FOLDER, Trainer
from hamron.train.progress import PROGRESS_FILE
from hamron.train.workers import merge_stats, worker_seed
from tests.train.test_ppo import tiny_config, tiny_scenario
from tests.train.test_training_checkpoint import assert_same, without_clocks

UPDATE = 16 * 4 * 2  # robot-steps per update: T=16 x 4 environments x 2 robots


def two_workers(**kw) -> TrainConfig:
    return tiny_config(**({"num_envs": 4, "workers": 2, "total_steps": 4 * UPDATE} | kw))


def test_stopped_and_resumed_two_worker_run_equals_uninterrupted(tmp_path):
    with Trainer(two_workers(snapshot_every=2), tmp_path / "a", scenario=tiny_scenario()) as a:
        a.train(progress=False)
    with Trainer(two_workers(snapshot_every=2), tmp_path / "b", scenario=tiny_scenario()) as b:
        b.train(progress=False, stop_after=2)
    assert b.update == 2
    saved = read_checkpoint(tmp_path / "b" / TRAINING_FILE)
    assert len(saved["workers"]) == 1
    assert not torch.equal(saved["workers"][0]["carry"]["hidden"], saved["carry"]["hidden"])  # worker 1's own robots
    with Trainer.from_checkpoint(tmp_path / "b") as c:
        assert c.update == 2
        c.train(progress=False)
    assert c.update == a.update == 4 and c.global_step == a.global_step == 4 * UPDATE
    assert_same(without_clocks(read_checkpoint(tmp_path / "a" / TRAINING_FILE)), without_clocks(read_checkpoint(tmp_path / "b" / TRAINING_FILE)))
    # Both clocks go on across the resume.
    clocks = [read_checkpoint(tmp_path / "b" / SNAPSHOT_FOLDER / f"policy_{k * UPDATE:010d}.pt")["progress"] for k in (2, 4)]
    assert clocks[1]["wall_time"] > clocks[0]["wall_time"] > 0 and clocks[1]["elapsed_s"] > clocks[0]["elapsed_s"] > clocks[0]["wall_time"]
    snaps = sorted(p.name for p in (tmp_path / "a" / SNAPSHOT_FOLDER).iterdir())
    assert snaps == [f"policy_{2 * UPDATE:010d}.pt", f"policy_{4 * UPDATE:010d}.pt"]
    assert_same(read_checkpoint(tmp_path / "a" / SNAPSHOT_FOLDER / snaps[-1])["model"], read_checkpoint(tmp_path / "a" / POLICY_FILE)["model"])


def test_two_workers_learn_from_both_halves(tmp_path):
    """The averaged gradient is not rank 0's alone: the weights differ from a 1-process run on
    rank 0's environments only (same seed, same minibatch split)."""
    with Trainer(two_workers(total_steps=UPDATE), tmp_path / "two", scenario=tiny_scenario()) as two:
        two.train(progress=False)
    one = Trainer(tiny_config(num_envs=2, total_steps=UPDATE // 2), tmp_path / "one", scenario=tiny_scenario())
    one.train(progress=False)
    assert one.update == two.update == 1
    # rank 0 of the 2-worker run saw exactly the 1-process run's rollout (same seed, 2 environments)
    w1, w2 = one.net.state_dict(), two.net.state_dict()
    assert any(not torch.equal(w1[k], w2[k]) for k in w1)


def test_worker_seeds():
    assert worker_seed(7, 0) == 7  # one worker trains exactly as before
    assert len({worker_seed(7, r) for r in range(4)}) == 4
    assert worker_seed(7, 1) != worker_seed(8, 1)


def test_environments_must_split_evenly():
    with pytest.raises(ValidationError, match="workers: 2 processes cannot share num_envs = 3"):
        TrainConfig(num_envs=3, workers=2)


def test_merge_stats_weights_episode_means_by_episodes():
    a = {"charts/success_rate": 1.0, "charts/episodes": 3.0, "reward_goal": 0.2, "losses/value_loss": 1.0}
    b = {"charts/success_rate": 0.0, "charts/episodes": 1.0, "reward_goal": 0.4, "losses/value_loss": 3.0}
    c = {"reward_goal": 0.6, "losses/value_loss": 2.0}  # no episode ended on this worker
    m = merge_stats([a, b, c])
    assert m["charts/success_rate"] == pytest.approx(0.75) and m["charts/episodes"] == 4.0
    assert m["reward_goal"] == pytest.approx(0.4) and m["losses/value_loss"] == pytest.approx(2.0)


# ------------------------------------------------------------------ the processes
SMALL = ["--scenario", "open_crossing", "--robots", "2", "--num-envs", "4", "--workers", "2", "--rollout-steps", "16",
         "--chunk-len", "8", "--num-minibatches", "2", "--update-epochs", "1", "--eval-every", "1000", "--threads", "1"]  # fmt: skip


def start_train(run: Path, steps: int, *extra: str, options: list[str] = SMALL) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "hamron.cli", "train", "--run", str(run), *options, "--steps", str(steps), "--no-progress", *extra]
    env = os.environ | {"XDG_CONFIG_HOME": str(run.parent)}
    return subprocess.Popen(cmd, start_new_session=True, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def workers_of(pid: int, module: str = "hamron.train.workers") -> list[int]:
    """The children of ``pid`` that run ``module``."""
    out = subprocess.run(["ps", "-o", "pid=,args=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(line.split()[0]) for line in out.splitlines() if module in line]


def wait_for_update(run: Path, at_least: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"training exited early:\n{proc.stdout.read()}")
        try:
            if json.loads((run / PROGRESS_FILE).read_text())["update"] >= at_least:
                return
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"no update {at_least} within {timeout} s")


def signal_after_two_updates(run: Path, proc: subprocess.Popen, module: str, kill_child: bool, timeout: float) -> tuple[str, int]:
    """Once the run ``proc`` trains has done 2 updates: SIGKILL its one child running ``module``
    (``kill_child``), or else SIGTERM its process group. Returns its output once it has ended,
    and the child's pid."""
    try:
        wait_for_update(run, 2, proc)
        kids = workers_of(proc.pid, module)
        assert len(kids) == 1
        if kill_child:
            os.kill(kids[0], signal.SIGKILL)
        else:
            os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return out, kids[0]


def assert_stopped_with_checkpoint(run: Path, proc: subprocess.Popen, out: str, kid: int) -> dict:
    """The run stopped cleanly, its checkpoint at its last step, the child gone; the checkpoint."""
    assert proc.returncode == 0, out
    assert "stopped at step" in out
    progress = json.loads((run / PROGRESS_FILE).read_text())
    assert progress["status"] == "stopped" and progress["last_checkpoint_step"] == progress["step"]
    assert not Path(f"/proc/{kid}").exists() or "Z" in Path(f"/proc/{kid}/stat").read_text().split()[2]
    return read_checkpoint(run / TRAINING_FILE)


def assert_failed_and_resumes(run: Path, proc: subprocess.Popen, out: str, error: str, update_steps: int, options: list[str] = SMALL) -> None:
    """The run failed at once with ``error``, its last checkpoint intact, and resumes from it."""
    assert proc.returncode == 1, out
    assert f"hamron train: error: {error}" in out
    assert "is intact: continue with --resume" in out
    progress = json.loads((run / PROGRESS_FILE).read_text())
    assert progress["status"] == "failed"
    saved = progress["last_checkpoint_step"]
    assert saved >= 2 * update_steps
    resumed = start_train(run, saved + 2 * update_steps, "--resume", "--checkpoint-every", "1", options=options)
    out, _ = resumed.communicate(timeout=180)
    assert resumed.returncode == 0, out
    assert json.loads((run / PROGRESS_FILE).read_text())["step"] == saved + 2 * update_steps


def test_sigterm_to_the_group_stops_every_process_with_a_checkpoint(tmp_path):
    run = tmp_path / "runs" / "stop"
    proc = start_train(run, 10_000 * 128, "--checkpoint-every", "1000")
    out, kid = signal_after_two_updates(run, proc, "hamron.train.workers", kill_child=False, timeout=120)
    assert len(assert_stopped_with_checkpoint(run, proc, out, kid)["workers"]) == 1


def test_a_killed_worker_fails_the_run_at_once_and_it_resumes(tmp_path):
    run = tmp_path / "runs" / "kill"
    proc = start_train(run, 10_000 * 128, "--checkpoint-every", "1")
    out, _ = signal_after_two_updates(run, proc, "hamron.train.workers", kill_child=True, timeout=60)  # not the group's 600 s
    assert_failed_and_resumes(run, proc, out, "another process of this data-parallel run ended", 128)
