"""The sandbox's public surface: listeners, messages, attributes that exist from the start, and
totals that are the episode log's figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hamron_app.sandbox import Sandbox, sandbox_scenario
from hamron_app.server import TickThread

from hamron.cli import main
from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.metrics import MEANS
from hamron.sim.scenario import load_scenario, save_scenario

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


def simulate_json(capsys, *argv: str) -> dict:
    """``hamron simulate ... --json``'s output."""
    capsys.readouterr()
    assert main(["simulate", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def assert_same_figure(mine: float | None, theirs: float | None, name: str) -> None:
    assert (mine is None) == (theirs is None), name
    assert mine is None or mine == pytest.approx(theirs), name


def test_totals_are_the_figures_hamron_simulate_reports(make_client, small_dir, workspace, capsys):
    """The small scenario draws nothing at random and ``straight`` is deterministic: an episode in
    the sandbox is the episode ``hamron simulate`` runs, and the totals are the figures it prints."""
    c = make_client("small", policy="straight")
    sb = c.app.state.sandbox
    first = c.get("/api/state").json()["metrics"]["total"]
    assert first["robot_episodes"] == 0 and all(first[k] is None for k in MEANS)  # means over nothing
    c.post("/api/sim/step", json={"steps": 500})
    c.post("/api/sim/play")  # the second episode
    c.post("/api/sim/pause")
    total = c.post("/api/sim/step", json={"steps": 500}).json()["metrics"]["total"]
    out = simulate_json(capsys, "--scenario", "small", "--workspace", str(workspace), "--policy", "straight", "--episodes", "2")
    m, n = out["metrics"], out["robot_episodes"]
    assert total["episodes"] == 2 and total["robot_episodes"] == n == 2 * sb.sim.R
    for mine, theirs in [("successes", "success"), ("collisions", "collision"), ("timeouts", "timeout")]:
        assert total[mine] == round(m[theirs]["mean"] * n)
    for k in MEANS:
        assert_same_figure(total[k], m[k]["mean"], k)
    assert total["intrusion_ratio"] > 0 and total["intrusion_ratio_pred"] > 0  # its robots pass near its humans


def test_random_episodes_are_the_ones_hamron_simulate_runs(capsys):
    """On a scenario drawn at random, the sandbox's episode k (seed k) is ``hamron simulate
    --episodes 1 --seed k`` (one environment seeded k) and ``evaluate``'s batch k: the same
    robot-episodes, counter for counter, and the same figures."""
    sc = load_scenario("open_crossing").with_robots(2)
    sb = Sandbox(sc, policy="straight", seed=0)
    for _ in range(4):
        sb.step(500)
        sb.play()  # the next episode, seed + 1
        sb.pause()
    log = evaluate(load_policy("straight", sc.sim), sandbox_scenario(sc), episodes=4, seed=0, batch=1)
    assert len(log) == len(sb.log) == 8
    for mine, theirs in zip(sb.log.arrays(), log.arrays(), strict=True):
        np.testing.assert_array_equal(mine, theirs)
    # A mix of outcomes, and predicted intrusions that are not the distance ones.
    assert 0 < log.counts()["success"] < len(log) and sum(log.intrusions_pred) > 0
    assert log.intrusions_pred != log.intrusions
    # hamron simulate, one episode per seed, pooled: each mean weighs the robot-episodes it is over.
    runs = [simulate_json(capsys, "--scenario", "open_crossing", "--robots", "2", "--policy", "straight", "--episodes", "1", "--seed", str(k))["metrics"] for k in range(4)]
    total = sb.metrics().total
    assert (total.successes, total.collisions, total.timeouts) == tuple(round(sum(r[k]["mean"] * r[k]["n"] for r in runs)) for k in ("success", "collision", "timeout"))
    for k in MEANS:
        n = sum(r[k]["n"] for r in runs)
        pooled = sum(r[k]["mean"] * r[k]["n"] for r in runs if r[k]["n"]) / n
        assert_same_figure(getattr(total, k), pooled, k)
    assert total.travel_length != pytest.approx(total.travel_length_all)


def test_metrics_panel_shows_the_totals_figures(make_client, small_dir):
    c = make_client("small", policy="straight")
    gui = c.app.state.gui
    assert "intrusion ratio n/a (predicted n/a)" in gui.metrics_md.content  # nothing finished yet
    m = c.post("/api/sim/step", json={"steps": 500}).json()["metrics"]
    tot, text = m["total"], gui.metrics_md.content
    assert f"intrusion ratio {tot['intrusion_ratio']:.1f}% (predicted {tot['intrusion_ratio_pred']:.1f}%)" in text
    assert f"(predicted {m['episode_intrusion_ratio_pred']:.1f}%)" in text
    assert "length n/a over successes" in text and tot["travel_length"] is None  # no robot arrives
    assert f"length {tot['travel_length_all']:.1f} m over all" in text


def test_episode_intrusion_ratio_averages_the_robots(make_client, small_dir):
    c = make_client("small", policy="straight")
    sb = c.app.state.sandbox
    m = c.post("/api/sim/step", json={"steps": 12}).json()["metrics"]
    steps, intrusions, predicted = sb.state.ep_steps[0], sb.state.ep_intrusions[0], sb.state.ep_intrusions_pred[0]
    assert (steps == 12).all()
    assert m["episode_intrusion_ratio"] == pytest.approx(float(np.mean(100 * intrusions / 12)))
    assert m["episode_intrusion_ratio_pred"] == pytest.approx(float(np.mean(100 * predicted / 12)))
