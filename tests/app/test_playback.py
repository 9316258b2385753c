"""The tick thread: playback at speed / dt ticks per second, looping episodes, pausing."""

from __future__ import annotations

import time

from hamron.sim.scenario import save_scenario

from .conftest import small_scenario


def wait_until(fn, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if fn():
            return True
        time.sleep(0.05)
    raise AssertionError("timed out")


def test_play_pause_and_loop(make_client, scenario_dir):
    sc = small_scenario("short")
    sc = sc.model_copy(update={"sim": sc.sim.model_copy(update={"max_steps": 6})})
    save_scenario(sc, scenario_dir)
    c = make_client("short", policy="straight", tick=True)
    state = lambda: c.get("/api/state").json()  # noqa: E731
    c.post("/api/sim/settings", json={"speed": 8.0})
    c.post("/api/sim/play")
    wait_until(lambda: state()["metrics"]["t"] >= 3)
    # Without looping, playback stops on the episode's last frame.
    wait_until(lambda: state()["metrics"]["episode_over"])
    s = state()
    assert not s["playing"] and s["metrics"]["t"] == 6 and s["metrics"]["timed_out"] + s["metrics"]["arrived"] + s["metrics"]["collided"] == 3
    assert s["metrics"]["tick_rate"] >= 0.0
    # With looping, the next episodes start by themselves.
    c.post("/api/sim/settings", json={"loop": True})
    c.post("/api/sim/play")
    wait_until(lambda: state()["metrics"]["total"]["episodes"] >= 3)
    c.post("/api/sim/pause")
    t = state()["metrics"]["t"]
    time.sleep(0.5)
    assert state()["metrics"]["t"] == t and not state()["playing"]
