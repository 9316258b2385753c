"""bench/time_to_target.py over a run's snapshots: the first snapshot on target, its clocks, and
a target never reached."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hamron.train.ppo import Trainer
from tests.train.test_ppo import tiny_config, tiny_scenario

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "time_to_target.py"


def run_script(run: Path, *args: str) -> str:
    out = subprocess.run([sys.executable, str(SCRIPT), str(run), "--episodes", "2", *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_time_to_target_reads_the_snapshots_in_order(tmp_path):
    run = tmp_path / "run"
    Trainer(tiny_config(snapshot_every=2), run, scenario=tiny_scenario()).train(progress=False)
    assert len(list((run / "snapshots").iterdir())) == 2
    easy = run_script(run, "--success", "0", "--collision", "1")
    rows = [line for line in easy.splitlines() if line.strip().split(" ")[0].replace(",", "").isdigit()]
    assert len(rows) == 1 and rows[0].endswith("<- first on target")  # stops at the first snapshot on target
    assert rows[0].split()[0] == "128"  # after update 2 of 64 robot-steps
    assert "time to target:" in easy and "128 robot-steps" in easy
    never = run_script(run, "--success", "1.01", "--all")
    assert "time to target: not reached" in never
    assert sum(line.strip().startswith(("128", "256")) for line in never.splitlines()) == 2
