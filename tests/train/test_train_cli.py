"""`hamron train` as a user runs it: a subprocess stopped by SIGTERM, then resumed."""

import os
import signal
import subprocess
import sys
import time

from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, read_checkpoint
from hamron.train.recorder import read_scalars

ARGS = ["--scenario", "open_crossing", "--robots", "2", "--num-envs", "2", "--rollout-steps", "16", "--chunk-len", "8",
        "--num-minibatches", "2", "--update-epochs", "1", "--checkpoint-every", "1", "--eval-every", "2", "--no-progress"]  # fmt: skip


def hamron(*args, **kw):
    env = dict(os.environ, XDG_CONFIG_HOME=kw.pop("xdg"), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "hamron.cli", "train", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def test_sigterm_saves_and_resume_appends(tmp_path):
    run = tmp_path / "runs" / "cli_run"
    p = hamron("--run", str(run), "--steps", "100k", *ARGS, xdg=str(tmp_path))
    deadline = time.time() + 240
    while not (run / TRAINING_FILE).exists() and time.time() < deadline:
        time.sleep(0.5)
    assert (run / TRAINING_FILE).exists(), p.communicate()[0]
    time.sleep(2)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0, out
    assert "stopped at step" in out
    first = read_checkpoint(run / TRAINING_FILE)["progress"]["global_step"]
    assert 0 < first < 100_000

    # A second run in the same folder without --resume is refused; --resume continues.
    p = hamron("--run", str(run), "--steps", "100k", *ARGS, xdg=str(tmp_path))
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 2 and "--resume" in out
    budget = first + 2 * 64
    p = hamron("--run", str(run), "--resume", "--steps", str(budget), "--no-progress", xdg=str(tmp_path))
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out
    assert f"resuming {run}" in out and "finished at step" in out
    assert read_checkpoint(run / TRAINING_FILE)["progress"]["global_step"] >= budget
    assert (run / POLICY_FILE).is_file()
    steps = [s for s, _ in read_scalars(run / "train.rrd")["charts/SPS"]]
    assert min(steps) <= first < max(steps)  # both sessions' scalars are in the recording
    assert steps == sorted(steps)


def test_bad_run_name_refused(tmp_path):
    p = hamron("--run", str(tmp_path / ".." / "x"), *ARGS, xdg=str(tmp_path))
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and "run" in out
