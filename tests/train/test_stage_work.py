"""bench/stage_work.py: each stage of an update timed, and the bound on the cores computed from them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "stage_work.py"


def test_the_bound_is_the_cores_times_the_steps_over_the_stages_core_time():
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--updates", "1", "--compile", "none", "--cores", "3"], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr
    text = out.stdout
    steps = int(re.search(r"([\d,]+) robot-steps an update", text).group(1).replace(",", ""))
    assert steps == 64 * 3 * 32  # the default TrainConfig on paper_default with 3 robots
    ms = {name: float(re.search(rf"{name}: median (\d+) ms", text).group(1)) for name in ("collect", "proximal", "learn")}
    assert all(v > 0 for v in ms.values())
    with_prox, without = (float(v) for v in re.search(r"core time an update: (\d+) ms with the proximal pass, (\d+) ms without", text).groups())
    assert abs(with_prox - sum(ms.values())) <= 2 and abs(without - ms["collect"] - ms["learn"]) <= 2  # each printed rounded
    bounds = [float(v.replace(",", "")) for v in re.findall(r"bound on 3 cores, [^:]+: ([\d,]+) robot-steps/s", text)]
    assert len(bounds) == 2
    assert abs(bounds[0] - 3 * steps / (with_prox / 1e3)) / bounds[0] < 0.01
    assert abs(bounds[1] - 3 * steps / (without / 1e3)) / bounds[1] < 0.01
