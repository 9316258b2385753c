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
    # With looping, the next episodes start by themselves.
    c.post("/api/sim/settings", json={"loop": True})
    c.post("/api/sim/play")
    wait_until(lambda: state()["metrics"]["total"]["episodes"] >= 3)
    assert state()["metrics"]["tick_rate"] > 0.0  # measured while playing
    c.post("/api/sim/pause")
    t = state()["metrics"]["t"]
    time.sleep(1.2)
    s = state()
    assert s["metrics"]["t"] == t and not s["playing"]
    assert s["metrics"]["tick_rate"] == 0.0  # paused: no tick in the last second


def test_tick_rate_is_the_rate_of_the_last_ticks(make_client, scenario_dir):
    save_scenario(small_scenario("short"), scenario_dir)
    c = make_client("short", policy="straight")  # no tick thread: the test ticks
    sb = c.app.state.sandbox
    assert sb.tick_rate() == 0.0 and not sb.tick()  # paused: a tick does nothing
    sb.set_loop(True)
    sb.play()
    gap, n = 0.03, 12
    start = time.perf_counter()
    for k in range(n):
        assert sb.tick()
        if k < n - 1:
            time.sleep(gap)
    elapsed = time.perf_counter() - start
    rate = sb.tick_rate()
    # The ticks were at least ``gap`` apart and all inside ``elapsed``.
    assert (n - 1) / elapsed <= rate <= 1.0 / gap, (rate, elapsed)
