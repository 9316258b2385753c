"""The "Humans see robots" setting in the sandbox: the scenario's ``sim.human.see_robots`` set from
the GUI toggle or ``POST /api/sim/settings``, kept by random draws and saved with the scenario (no
browser: handles keep their state)."""

from __future__ import annotations

import json

import numpy as np
from hamron_app import editor


def crowd_after(sb, steps: int) -> np.ndarray:
    sb.step(steps)
    return sb.state.human_pos[0].copy()


def test_the_setting_turns_the_crowd_toward_seeing_robots_and_back(make_client, scenario_dir):
    c = make_client("paper_default", policy="orca")
    sb, gui = c.app.state.sandbox, c.app.state.gui
    assert c.get("/api/state").json()["humans_see_robots"] is False  # the paper's setting
    start = sb.initial_state.robot_pos[0].copy()
    blind = crowd_after(sb, 30)

    s = c.post("/api/sim/settings", json={"humans_see_robots": True}).json()
    assert s["humans_see_robots"] and sb.sim.cfg.human.see_robots and gui.see_robots.value
    assert int(sb.state.t[0]) == 0 and not s["playing"]  # restarted, paused, with the same seed: the same draw
    np.testing.assert_allclose(sb.state.robot_pos[0], start)
    assert not editor.is_fixed(sb.scenario)  # still a random scenario: a setting, not an edit
    seeing = crowd_after(sb, 30)
    assert np.abs(seeing - blind).max() > 0.05  # the same episode, a crowd that now keeps away from robots

    sb.randomise(3)  # a new draw keeps the setting
    assert sb.scenario.sim.human.see_robots and sb.sim.cfg.human.see_robots
    gui.save("seen_crowd")
    saved = json.loads((scenario_dir / "seen_crowd.json").read_text())
    assert saved["sim"]["human"]["see_robots"] is True

    c.post("/api/sim/settings", json={"humans_see_robots": False})
    assert not sb.sim.cfg.human.see_robots and not gui.see_robots.value


def test_a_scenario_file_that_says_so_loads_with_the_toggle_on(make_client, scenario_dir):
    from hamron.sim.scenario import load_scenario

    doorway = load_scenario("doorway").model_dump(mode="json")
    doorway["name"] = "seen_doorway"
    doorway["sim"]["human"]["see_robots"] = True
    (scenario_dir / "seen_doorway.json").write_text(json.dumps(doorway))
    c = make_client("paper_default", policy="orca")
    sb, gui = c.app.state.sandbox, c.app.state.gui
    assert not gui.see_robots.value
    s = c.post("/api/scenario/load", json={"name": "seen_doorway"}).json()
    assert s["humans_see_robots"] and sb.sim.cfg.human.see_robots and gui.see_robots.value
    r = c.post("/api/sim/settings", json={"humans_see_robots": "maybe"})
    assert r.status_code == 422 and "humans_see_robots" in r.text  # refused by name, nothing changed
    assert sb.sim.cfg.human.see_robots


def test_the_checkbox_applies_the_setting_or_says_why_not(make_client, monkeypatch):
    from types import SimpleNamespace

    from hamron_app.editor import EditError

    c = make_client("paper_default", policy="orca")
    sb, gui = c.app.state.sandbox, c.app.state.gui
    said = []
    monkeypatch.setattr(gui, "notify", lambda level, text, client=None: said.append((level, text)))
    browser = SimpleNamespace(client=object())  # what a click in a browser sends
    gui.see_robots.value = True
    gui._see_robots_changed(browser)
    assert sb.sim.cfg.human.see_robots and not said

    def refuse(on):
        raise EditError("no draw of this scenario")

    monkeypatch.setattr(sb, "set_humans_see_robots", refuse)
    gui.see_robots.value = False
    gui._see_robots_changed(browser)
    assert said == [("error", "humans see robots refused: no draw of this scenario")]
    assert gui.see_robots.value and sb.sim.cfg.human.see_robots  # the box shows the setting as it stays
