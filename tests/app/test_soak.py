"""The soak test, short: ``bench/soak.py`` for about 20 s with fewer clients.

The same script as the 10-minute soak (its own server process on 127.0.0.1, a temporary
workspace, 10 robots and 30 humans with every overlay for every robot, HTTP clients that poll,
step, reset, change policies and edit, raw websocket clients of the scene that come and go), with
its figures read back from ``--json`` and checked here.

The tick-rate bound is lenient: the sandbox is asked for 40 ticks/s (speed 10x) and holds about
40 on an idle 2-core machine; here it must hold 10, half the soak's target of 20. A stall (a
handler holding the sandbox's lock, a dead tick thread, a deadlock) drops it towards 0 and fails
the bound, while a busy CI machine, where the test's own HTTP and scene clients and a neighbour
share the two cores, still clears it. Memory keeps the soak's bound (< 10% after
the warm-up): a short run grows by about 1%, so only a real leak trips it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SOAK = Path(__file__).resolve().parents[2] / "bench" / "soak.py"
LENIENT_TICK_RATE = 10.0  # ticks/s (see the module docstring)
MAX_RSS_GROWTH = 0.10
EDITS = ("add_obstacle", "add_human", "delete_obstacle", "delete_human")


def test_short_soak_has_no_errors_keeps_ticking_and_memory_bounded(tmp_path):
    out = tmp_path / "soak.json"
    args = [
        "--minutes", "0.35", "--warmup-s", "6", "--report-every", "5", "--http-clients", "6", "--viser-clients", "2",
        "--wait-s", "0.1", "0.5", "--min-tick-rate", str(LENIENT_TICK_RATE), "--max-rss-growth", str(MAX_RSS_GROWTH),
        "--json", str(out),
    ]  # fmt: skip
    run = subprocess.run([sys.executable, str(SOAK), *args], capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert out.exists(), run.stdout + run.stderr
    r = json.loads(out.read_text())
    printed = run.stdout[-4000:]

    assert r["errors"] == 0, (r["error_samples"], printed)
    assert r["requests"] >= 100, printed  # the clients did work: ~6 x 3 requests/s for ~20 s
    assert r["served"]["state"] >= 50
    # The routes that change the world ran and were accepted, not only refused.
    accepted = r["accepted"]
    assert all(accepted.get(op, 0) >= 1 for op in ("step", "reset", "policy", "play")), accepted
    assert sum(accepted.get(op, 0) for op in EDITS) >= 3, accepted
    # The scene's clients came and went, and each got the replay and live frames.
    assert r["viser_sessions"] >= 4 and r["viser_messages"] > 0, printed

    assert len(r["tick_rates"]) >= 2, printed
    assert min(r["tick_rates"]) >= LENIENT_TICK_RATE, printed
    assert 0 < r["rss_warm"] and r["rss_growth"] < MAX_RSS_GROWTH, printed
    assert run.returncode == 0, printed  # the script's own verdict agrees
