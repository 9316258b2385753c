"""The sandbox's public surface: listeners, messages, attributes that exist from the start, and
totals that are the episode log's figures."""

from __future__ import annotations

import numpy as np
import pytest
from hamron_app.sandbox import sandbox_scenario
from hamron_app.server import TickThread

from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.scenario import save_scenario

from .conftest import free_spot, ray_to, small_scenario


@pytest.fixture
def small_dir(scenario_dir):
    save_scenario(small_scenario(), scenario_dir)
    return scenario_dir


def test_listeners_get_the_current_frame_then_every_change(make_client, small_dir):
    c = make_client("small", policy="straight")
    sb = c.app.state.sandbox
    frames, messages = [], []
    sb.add_listener(frames.append)
    sb.on_message(lambda level, text: messages.append((level, text)))
    assert [f.t for f in frames] == [0]  # the frame on screen, at once
    sb.step(2)
    sb.select(1)
    assert [f.t for f in frames] == [0, 2, 2] and frames[-1].selected == 1
    assert frames[-1].terms.shape == (2, sb.sim.R, 4)  # the reward terms of the steps so far
    sb.play()
    sb.stop_on_error(RuntimeError("boom"))
    assert not sb.playing and messages == [("error", "simulation stopped: RuntimeError: boom")]
    assert len(frames) == 4  # play published; the error did not (a listener may be what failed)
    sb.clear_listeners()
    sb.step()
    sb.notify("info", "nobody hears this")
    assert len(frames) == 4 and len(messages) == 1


def attributes(*objects) -> list[set[str]]:
    return [set(vars(o)) for o in objects]


def test_every_attribute_exists_from_construction(make_client, small_dir, checkpoint_dir):
    """Whatever the sandbox, the GUI, the editor tools and the scene go through, they create no
    attribute after their constructor."""
    c = make_client("small")
    app = c.app
    sb, gui, scene = app.state.sandbox, app.state.gui, app.state.scene
    tools = gui.tools
    thread = TickThread(sb)
    before = attributes(sb, gui, tools, scene, thread)
    thread.start()
    c.post("/api/sim/step", json={"steps": 200})  # to the episode's end
    c.post("/api/sim/play")
    c.post("/api/sim/pause")
    c.post("/api/sim/settings", json={"speed": 2, "loop": True, "selected": 1})
    c.post("/api/policy", json={"robot": 0, "policy": "orca"})
    thread.stop()
    scene.set_overlays(all_robots=True, lidar_hits=True, fov2=True, hide_dropped=True)
    tools.set_tool("obstacle")
    x, y = free_spot(c.get("/api/state").json(), tools.radius)
    tools.on_click(ray_to(x, y))
    tools.on_click(ray_to(x, y))  # refused: overlaps
    tools.set_tool("wall")
    tools.on_click(ray_to(-1.0, 5.0))
    tools.on_click(ray_to(1.0, 5.0))
    tools.set_tool("select")
    tools.on_click(ray_to(x, y))
    assert tools.selected is not None
    tools.move_selected(x, y - 0.5)
    tools.delete_selected()
    tools.randomise(seed=1)
    gui.save("attrs_check")
    c.post("/api/scenario/load", json={"name": "paper_default"})
    sb.reset(4)
    assert attributes(sb, gui, tools, scene, thread) == before


def test_totals_are_the_figures_hamron_simulate_reports(make_client, small_dir):
    """The small scenario draws nothing at random and ``straight`` is deterministic: an episode in
    the sandbox is the episode ``evaluate`` runs, and the totals are its episode log's."""
    c = make_client("small", policy="straight")
    sb = c.app.state.sandbox
    first = c.get("/api/state").json()["metrics"]["total"]
    assert first["robot_episodes"] == 0 and first["intrusion_ratio"] is None  # a mean over nothing
    c.post("/api/sim/step", json={"steps": 500})
    c.post("/api/sim/play")  # the second episode
    c.post("/api/sim/pause")
    total = c.post("/api/sim/step", json={"steps": 500}).json()["metrics"]["total"]
    sc = sandbox_scenario(small_scenario())
    log = evaluate(load_policy("straight", sc.sim), sc, episodes=2)
    summary, counts = log.summary(), log.counts()
    assert total["episodes"] == 2 and total["robot_episodes"] == len(log) == 2 * sb.sim.R
    assert (total["successes"], total["collisions"], total["timeouts"]) == (counts["success"], counts["collision"], counts["timeout"])
    assert total["intrusion_ratio"] == pytest.approx(summary["intrusion_ratio"].mean)
    assert total["intrusion_ratio"] > 0  # the small scenario's robots pass near its humans


def test_episode_intrusion_ratio_averages_the_robots(make_client, small_dir):
    c = make_client("small", policy="straight")
    sb = c.app.state.sandbox
    m = c.post("/api/sim/step", json={"steps": 12}).json()["metrics"]
    steps, intrusions = sb.state.ep_steps[0], sb.state.ep_intrusions[0]
    assert (steps == 12).all()
    assert m["episode_intrusion_ratio"] == pytest.approx(float(np.mean(100 * intrusions / 12)))
