"""`hamron train` as a user runs it: a subprocess stopped by SIGTERM, then resumed; which options a
resumed run takes, repeats or refuses."""

import os
import signal
import subprocess
import sys
import time

from hamron.cli import main
from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, read_checkpoint
from hamron.recording.reader import read_scalars

SMALL = ["--scenario", "open_crossing", "--robots", "2", "--num-envs", "2", "--rollout-steps", "16", "--chunk-len", "8",
         "--num-minibatches", "2", "--update-epochs", "1", "--no-progress"]  # fmt: skip
UPDATE = 2 * 2 * 16  # robot-steps per update of SMALL
ARGS = [*SMALL, "--checkpoint-every", "1", "--eval-every", "2"]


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
    budget = first + 2 * UPDATE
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
    assert p.returncode == 2 and "the run name must be" in out


def test_resume_applies_run_settings_and_accepts_repeated_ones(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    run = tmp_path / "runs" / "r"
    assert main(["train", "--run", str(run), "--steps", str(2 * UPDATE), *SMALL]) == 0
    saved = read_checkpoint(run / TRAINING_FILE)
    assert saved["progress"]["update"] == 2 and saved["train_config"]["checkpoint_every"] == 10
    # --steps and --checkpoint-every change; --seed 0 and --num-envs 2 repeat the saved values.
    args = ["--resume", "--steps", str(4 * UPDATE), "--checkpoint-every", "3", "--seed", "0", "--num-envs", "2", "--no-progress"]
    assert main(["train", "--run", str(run), *args]) == 0
    data = read_checkpoint(run / TRAINING_FILE)
    assert data["progress"]["update"] == 4
    assert data["train_config"]["total_steps"] == 4 * UPDATE and data["train_config"]["checkpoint_every"] == 3
    assert data["train_config"]["seed"] == 0 and data["train_config"]["num_envs"] == 2


def test_resume_refuses_a_changed_training_setting(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    run = tmp_path / "runs" / "r"
    assert main(["train", "--run", str(run), "--steps", str(UPDATE), *SMALL]) == 0
    before = (run / TRAINING_FILE).read_bytes()
    rrd = (run / "train.rrd").read_bytes()
    capsys.readouterr()
    assert main(["train", "--run", str(run), "--resume", "--steps", str(3 * UPDATE), "--update-epochs", "3"]) == 2
    err = capsys.readouterr().err
    assert "--update-epochs 3 differs from the run's saved value (--update-epochs 1)" in err
    assert main(["train", "--run", str(run), "--resume", "--no-stagger-episodes"]) == 2
    assert "--no-stagger-episodes differs from the run's saved value (--stagger-episodes)" in capsys.readouterr().err
    # Refused before anything was touched.
    assert (run / TRAINING_FILE).read_bytes() == before and (run / "train.rrd").read_bytes() == rrd


def test_nice_lowers_the_priority_of_every_thread():
    # os.nice alone changes the calling thread only (Linux): the threads already running keep theirs.
    code = (
        "import os, threading, time, numpy\n"
        "threading.Thread(target=time.sleep, args=(2,), daemon=True).start()\n"
        "from hamron.train.cli import lower_priority\n"
        "lower_priority(5)\n"
        "print(sorted({os.getpriority(os.PRIO_PROCESS, int(t)) for t in os.listdir('/proc/self/task')}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert out.returncode == 0 and out.stdout.strip() == f"[{min(base + 5, 19)}]", out.stderr
