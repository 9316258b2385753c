"""Faults during training: a checkpoint write that fails stops the run cleanly and leaves the
previous checkpoint; ``hamron train`` killed with SIGKILL at chosen points (one of them in the
middle of a checkpoint write) and resumed ends bit-identical to an uninterrupted run, losing at
most one checkpoint interval of steps per kill."""

from __future__ import annotations

import errno
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import torch

from hamron.cli import main
from hamron.files import FAULT_PAUSE_ENV
from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, read_checkpoint
from hamron.recording.reader import read_scalars
from tests.train.test_training_checkpoint import assert_same, without_clocks

SMALL = ["--scenario", "open_crossing", "--robots", "2", "--num-envs", "2", "--rollout-steps", "16", "--chunk-len", "8",
         "--num-minibatches", "2", "--update-epochs", "1", "--eval-every", "1000", "--checkpoint-every", "1", "--threads", "1"]  # fmt: skip
UPDATE = 2 * 2 * 16  # robot-steps per update of SMALL (= one checkpoint interval)
UPDATES = 8
BUDGET = ["--steps", str(UPDATES * UPDATE)]




def assert_same_training(a: Path, b: Path) -> None:
    """Two run folders end in the same training state (weights, optimiser, RNGs, environments,
    step count) and the same exported policy, bit for bit."""
    assert_same(without_clocks(read_checkpoint(a / TRAINING_FILE)), without_clocks(read_checkpoint(b / TRAINING_FILE)))
    assert_same(read_checkpoint(a / POLICY_FILE)["model"], read_checkpoint(b / POLICY_FILE)["model"])


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    """The uninterrupted run (in this process: the same code, seed and thread count)."""
    root = tmp_path_factory.mktemp("reference")
    env = {"XDG_CONFIG_HOME": str(root)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        assert main(["train", "--run", str(root / "runs" / "ref"), *SMALL, *BUDGET, "--no-progress"]) == 0
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    return root / "runs" / "ref"


# ------------------------------------------------------------------ failed writes
def fail_checkpoint_write(monkeypatch, at: int, how: str) -> dict:
    """Make the ``at``-th write of checkpoint.pt fail as ``how`` says; the returned dict gets
    the checkpoint's bytes as they were when the write failed (``before``)."""
    seen = {"writes": 0}

    def failing_now(target: str) -> bool:
        if ".checkpoint.pt." not in Path(target).name:
            return False
        seen["writes"] += 1
        if seen["writes"] != at:
            return False
        ckpt = Path(target).parent / TRAINING_FILE
        seen["before"] = ckpt.read_bytes() if ckpt.exists() else None
        return True

    if how == "disk full":  # part of the file is written, then the disk is full
        real_save = torch.save

        def save(obj, f, *a, **kw):
            if not failing_now(str(f)):
                return real_save(obj, f, *a, **kw)
            Path(f).write_bytes(b"PK\x03\x04 half a checkpoint")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(torch, "save", save)
    else:  # read-only folder: the temporary file cannot even be created
        real_mkstemp = tempfile.mkstemp

        def mkstemp(*a, **kw):
            if failing_now(os.path.join(kw.get("dir", ""), kw.get("prefix", "") + "x")):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), kw.get("dir"))
            return real_mkstemp(*a, **kw)

        monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    return seen


@pytest.mark.parametrize(("how", "reason"), [("disk full", "No space left on device"), ("read-only", "Read-only file system")])
def test_a_failed_checkpoint_write_stops_the_run_cleanly_and_it_resumes(tmp_path, monkeypatch, capsys, reference_run, how, reason):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    run = tmp_path / "runs" / "r"
    ckpt = run / TRAINING_FILE
    with monkeypatch.context() as m:
        seen = fail_checkpoint_write(m, at=3, how=how)
        assert main(["train", "--run", str(run), *SMALL, *BUDGET, "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert f"hamron train: error: cannot write {ckpt}: {reason}; stopped at step {3 * UPDATE}" in err
    assert f"the last checkpoint, {ckpt} (step {2 * UPDATE}), is intact" in err
    assert "Traceback" not in err
    assert ckpt.read_bytes() == seen["before"]  # the failed write left the previous file
    assert read_checkpoint(ckpt)["progress"]["update"] == 2
    assert not list(run.glob("*.tmp"))
    # Later, with the disk writable again, the run continues from that checkpoint to the end.
    assert main(["train", "--run", str(run), "--resume", "--no-progress"]) == 0
    assert f"resuming {run} at step {2 * UPDATE}" in capsys.readouterr().out
    assert_same_training(reference_run, run)


def test_the_first_write_failing_says_there_is_no_checkpoint(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    run = tmp_path / "runs" / "r"
    fail_checkpoint_write(monkeypatch, at=1, how="disk full")
    assert main(["train", "--run", str(run), *SMALL, "--steps", str(2 * UPDATE), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "no checkpoint was written" in err and "Traceback" not in err
    assert not (run / TRAINING_FILE).exists() and not list(run.glob("*.tmp"))


# ------------------------------------------------------------------------ kill -9
class Session:
    """One ``hamron train`` subprocess whose output (progress bar included) is read as it comes."""

    def __init__(self, args: list[str], home: Path, fault: str | None = None):
        env = dict(os.environ, XDG_CONFIG_HOME=str(home), PYTHONUNBUFFERED="1", OMP_WAIT_POLICY="PASSIVE",
                   TQDM_MININTERVAL="0", TQDM_MINITERS="1")  # fmt: skip  (a bar line after every update)
        env.pop(FAULT_PAUSE_ENV, None)
        if fault is not None:
            env[FAULT_PAUSE_ENV] = fault
        self.p = subprocess.Popen([sys.executable, "-m", "hamron.cli", "train", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.chunks: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        while chunk := os.read(self.p.stdout.fileno(), 65536):
            self.chunks.append(chunk.decode(errors="replace"))

    @property
    def output(self) -> str:
        return "".join(self.chunks)

    def steps_done(self) -> int:
        """Robot-steps of completed updates, by the progress bar (drawn after each update)."""
        counts = re.findall(r"(\d+)/\d+ \[", self.output)
        return int(counts[-1]) if counts else 0

    def wait_for(self, done, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert self.p.poll() is None, f"hamron train ended early:\n{self.output[-3000:]}"
            assert time.monotonic() < deadline, f"timed out:\n{self.output[-3000:]}"
            time.sleep(0.01)

    def kill(self) -> int:
        """SIGKILL; returns the steps the process had completed."""
        done = self.steps_done()
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(timeout=30)
        self.reader.join(timeout=10)
        return max(done, self.steps_done())

    def finish(self, timeout: float = 120.0) -> str:
        self.p.wait(timeout=timeout)
        self.reader.join(timeout=10)
        assert self.p.returncode == 0, self.output[-3000:]
        return self.output


def test_kill_9_at_chosen_points_then_resume_is_bit_identical(tmp_path, reference_run):
    rng = random.Random(11)  # where the "random" kills fall, reproducibly
    run = tmp_path / "runs" / "k"
    ckpt = run / TRAINING_FILE
    resume = ["--run", str(run), "--resume"]
    kills = []  # (where, steps completed, steps in the checkpoint after the kill)

    def saved_step() -> int:
        return read_checkpoint(ckpt)["progress"]["global_step"] if ckpt.exists() else 0

    # 1. Mid-update: after the second update completed, a random instant into the third.
    s = Session(["--run", str(run), *SMALL, *BUDGET], tmp_path)
    s.wait_for(lambda: s.steps_done() >= 2 * UPDATE)
    time.sleep(rng.uniform(0.0, 0.3))
    kills.append(("during an update (rollout or learning)", s.kill(), saved_step()))

    # 2. During a checkpoint write: the new file complete under its temporary name, not yet
    #    renamed over checkpoint.pt (the fault hook holds it there).
    s = Session(resume, tmp_path, fault=f"{TRAINING_FILE}:2")
    s.wait_for(lambda: "hamron fault hook: paused before renaming" in s.output)
    assert list(run.glob(f".{TRAINING_FILE}.*.tmp"))  # the half-done write is on disk
    before = saved_step()
    kills.append(("during a checkpoint write", s.kill(), saved_step()))
    assert kills[-1][2] == before  # the old checkpoint is the one left

    # 3. Early in a resumed session: a random instant after it announced where it resumes.
    s = Session(resume, tmp_path)
    s.wait_for(lambda: "resuming" in s.output)
    time.sleep(rng.uniform(0.0, 0.5))
    kills.append(("just after resuming", s.kill(), saved_step()))

    out = Session(resume, tmp_path).finish()
    assert "finished at step" in out
    assert not list(run.glob("*.tmp"))  # the killed write's temporary file was cleared on resume

    for where, done, saved in kills:
        assert 0 <= done - saved <= UPDATE, (where, done, saved)  # at most one checkpoint interval lost
    assert kills[1][1] - kills[1][2] == UPDATE  # the write in flight was that update's
    assert_same_training(reference_run, run)
    steps = [step for step, _ in read_scalars(run / "train.rrd")["charts/SPS"]]  # the recording survived the kills
    assert max(steps) == UPDATES * UPDATE and set(steps) == {k * UPDATE for k in range(1, UPDATES + 1)}
    print("\nkill points (where, steps completed, steps saved):", kills)
