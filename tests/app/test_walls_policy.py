"""The policy for scenes with walls: robots on the automatic default run the walls policy where
the scene has walls (a procedural layout, polygons and boxes count), the plain default elsewhere,
and switch when a load or an edit brings or removes walls; a robot whose policy was picked keeps
it; a missing walls policy leaves the plain default, said once."""

from __future__ import annotations

import pytest
from hamron_app import editor
from hamron_app.catalog import DEFAULT_WALLS_POLICY, Catalog
from hamron_app.cli import build_parser
from hamron_app.sandbox import AUTO_POLICY, Sandbox, has_walls

from hamron import shipped
from hamron.sim.scenario import load_scenario
from tests.helpers import save_network_checkpoint

WALLS = "hamron_walls"  # the test's walls policy: a workspace checkpoint, found by name


def save_walls_checkpoint(workspace, name: str) -> str:
    """``checkpoints/NAME``: an untrained HAMRON network whose training scenario is doorway with
    global waypoints, as the generalist's is."""
    doorway = load_scenario("doorway")
    save_network_checkpoint(
        workspace / "checkpoints" / name,
        "hamron",
        doorway.with_planner(doorway.sim.planner.model_copy(update={"enabled": True})),
    )
    return name


@pytest.fixture
def walls_checkpoint(workspace, checkpoint_dir):
    """``checkpoints/hamron_walls``, written after ``hamron_tiny``: the newest ``hamron*``
    checkpoint, which the plain default must still not pick while it is the walls policy."""
    return save_walls_checkpoint(workspace, WALLS)


@pytest.fixture
def generalist(workspace, checkpoint_dir):
    """``checkpoints/hamron_generalist_3r`` in the workspace: the default setting's policy."""
    return save_walls_checkpoint(workspace, DEFAULT_WALLS_POLICY)


def messages(sb: Sandbox) -> list[tuple[str, str]]:
    """What the sandbox tells the user from now on."""
    out: list[tuple[str, str]] = []
    sb.on_message(lambda level, text: out.append((level, text)))
    return out


def policies(c) -> list[tuple[str, bool]]:
    return [(r["policy"], r["policy_auto"]) for r in c.get("/api/state").json()["robots"]]


def test_which_scenes_have_walls():
    assert not has_walls(load_scenario("paper_default")) and not has_walls(load_scenario("dense_crowd"))
    assert has_walls(load_scenario("doorway")) and has_walls(load_scenario("corridor"))
    assert has_walls(load_scenario("procedural"))  # a layout, no fixed wall
    paper = load_scenario("paper_default")
    assert has_walls(
        editor.add_polygon(editor.to_fixed(paper, editor.draw(paper, 0)), [(-5.5, 5.5), (-4.5, 5.5), (-5.0, 4.6)])
    )
    boxes = paper.model_dump()
    boxes["obstacles"]["random_boxes"]["count"] = 2
    assert has_walls(type(paper).model_validate(boxes))


def test_paper_default_keeps_the_plain_default(make_client, walls_checkpoint):
    c = make_client("paper_default", walls_policy=walls_checkpoint)
    sb = c.app.state.sandbox
    # hamron_walls is the newest hamron* checkpoint, yet the plain default is hamron_tiny.
    assert sb.best_policy() == "hamron_tiny" and c.get("/api/policies").json()["best"] == "hamron_tiny"
    assert policies(c) == [("hamron_tiny", True)] * 3
    s = c.get("/api/state").json()
    assert (s["walls_policy"], s["auto_policy"], s["walls_note"], s["waypoints"]) == (WALLS, "hamron_tiny", None, False)


def test_doorway_opens_with_the_walls_policy_and_its_planner(make_client, walls_checkpoint):
    c = make_client("doorway", walls_policy=walls_checkpoint)
    sb = c.app.state.sandbox
    assert policies(c) == [(WALLS, True)] * 3
    s = c.get("/api/state").json()
    assert s["auto_policy"] == WALLS and s["walls_note"] is None
    assert s["waypoints"] and s["waypoints_policy"] == WALLS  # trained with waypoints: the planner comes with it
    assert sb.state.plans is not None
    assert c.post("/api/sim/step", json={"steps": 3}).json()["stepped"] == 3


def test_edits_switch_the_robots_on_the_default_and_keep_a_picked_policy(make_client, walls_checkpoint):
    c = make_client("paper_default", walls_policy=walls_checkpoint)
    sb = c.app.state.sandbox
    assert c.post("/api/policy", json={"robot": 0, "policy": "orca"}).status_code == 200
    # A wall along the top border: the scene now has walls.
    r = c.post("/api/entities", json={"kind": "wall", "start": [-2.0, 5.6], "end": [2.0, 5.6]})
    assert r.status_code == 201, r.text
    assert policies(c) == [("orca", False), (WALLS, True), (WALLS, True)]
    assert sb.state.plans is not None  # the walls policy brought its planner
    # A robot added now is on the default too.
    spot = {"start": [-5.0, -5.2], "goal": [5.0, -5.2]}
    assert c.post("/api/entities", json={"kind": "robot", **spot}).status_code == 201
    assert policies(c)[-1] == (WALLS, True)
    # The wall deleted: back to the plain default; robot 0 keeps ORCA.
    wall = len(sb.scenario.walls) - 1
    assert c.delete(f"/api/entities/wall/{wall}").status_code == 200
    assert policies(c) == [("orca", False)] + [("hamron_tiny", True)] * 3
    assert sb.state.plans is None
    # A polygon counts as walls.
    sb.edit(lambda sc: editor.add_polygon(sc, [(-5.5, 5.5), (-4.5, 5.5), (-5.0, 4.6)]))
    assert policies(c) == [("orca", False)] + [(WALLS, True)] * 3
    # 'auto' puts robot 0 back on the default.
    assert c.post("/api/policy", json={"robot": 0, "policy": AUTO_POLICY}).json()["policies"] == [WALLS] * 4
    assert policies(c)[0] == (WALLS, True)


def test_a_policy_picked_for_every_robot_survives_loads(make_client, walls_checkpoint):
    c = make_client("paper_default", walls_policy=walls_checkpoint)
    assert c.post("/api/policy", json={"robot": "all", "policy": "social_force"}).status_code == 200
    for name in ("doorway", "paper_default", "procedural"):
        assert c.post("/api/scenario/load", json={"name": name}).status_code == 200
        assert policies(c) == [("social_force", False)] * len(policies(c)), name
    # --policy at start is a pick too.
    c = make_client("doorway", policy="orca", walls_policy=walls_checkpoint)
    assert policies(c) == [("orca", False)] * 3


def test_a_missing_walls_policy_leaves_the_plain_default_said_once(make_client, checkpoint_dir):
    c = make_client("paper_default")  # the default setting: hamron_generalist_3r, which this workspace lacks
    sb = c.app.state.sandbox
    told = messages(sb)
    assert sb.walls_policy == DEFAULT_WALLS_POLICY and sb.walls_note is None  # no walls yet: nothing to say
    assert c.post("/api/scenario/load", json={"name": "doorway"}).status_code == 200
    assert policies(c) == [("hamron_tiny", True)] * 3
    assert len(told) == 1 and told[0][0] == "warning", told
    assert DEFAULT_WALLS_POLICY in told[0][1] and "hamron_tiny" in told[0][1]
    s = c.get("/api/state").json()
    assert s["walls_note"] == told[0][1] and s["auto_policy"] == "hamron_tiny"
    gui = c.app.state.gui
    gui.refresh(sb.snapshot())
    assert DEFAULT_WALLS_POLICY in gui.walls_md.content and gui.walls.value == DEFAULT_WALLS_POLICY
    # Told once: other scenes with walls, edits, say nothing more.
    for name in ("corridor", "procedural", "doorway"):
        assert c.post("/api/scenario/load", json={"name": name}).status_code == 200
    assert len(told) == 1
    assert c.post("/api/scenario/load", json={"name": "paper_default"}).status_code == 200
    assert c.get("/api/state").json()["walls_note"] is None
    # Opening on a scene with walls: the note is there from the start (the CLI prints it).
    c = make_client("doorway")
    assert DEFAULT_WALLS_POLICY in c.app.state.sandbox.walls_note and policies(c) == [("hamron_tiny", True)] * 3


def test_the_setting_from_the_api_and_the_gui(make_client, generalist):
    c = make_client("doorway", walls_policy="none")
    sb = c.app.state.sandbox
    told = messages(sb)
    assert policies(c) == [("hamron_tiny", True)] * 3 and c.get("/api/state").json()["walls_policy"] is None
    s = c.post("/api/sim/settings", json={"walls_policy": generalist}).json()
    assert s["walls_policy"] == generalist and [r["policy"] for r in s["robots"]] == [generalist] * 3 and s["waypoints"]
    # The GUI shows the setting and the robots on the default.
    gui = c.app.state.gui
    gui.refresh(sb.snapshot())
    assert gui.walls.value == generalist and "(auto)" in gui.metrics_md.content
    s = c.post("/api/sim/settings", json={"walls_policy": "none"}).json()
    assert (
        s["walls_policy"] is None and [r["policy"] for r in s["robots"]] == ["hamron_tiny"] * 3 and not s["waypoints"]
    )
    gui.refresh(sb.snapshot())
    assert gui.walls.value == "none"
    # A name that does not exist is kept, with the plain default in its place and a note.
    s = c.post("/api/sim/settings", json={"walls_policy": "no_such_policy"}).json()
    assert s["walls_policy"] == "no_such_policy" and "no_such_policy" in s["walls_note"]
    assert [r["policy"] for r in s["robots"]] == ["hamron_tiny"] * 3
    assert [level for level, _ in told] == ["warning"]
    gui.refresh(sb.snapshot())
    assert gui.walls.value == "no_such_policy" and "no_such_policy" in gui.walls.options


def test_cli_flag(capsys):
    serve = lambda *a: build_parser().parse_args(["serve", *a])  # noqa: E731
    assert serve().walls_policy is None  # not given: create_app's default, DEFAULT_WALLS_POLICY
    assert serve("--walls-policy", "my_generalist").walls_policy == "my_generalist"
    assert serve("--walls-policy", "none").walls_policy == "none"  # the sandbox reads it as off (below)
    with pytest.raises(SystemExit):
        serve("--help")
    assert DEFAULT_WALLS_POLICY in " ".join(capsys.readouterr().out.split())  # the help names the default


def test_the_default_setting_finds_the_generalist_and_none_turns_it_off(workspace, generalist, monkeypatch):
    monkeypatch.setattr(shipped, "checkpoint_names", lambda: ())
    cat = Catalog(workspace)
    on = Sandbox(load_scenario("doorway"), catalog=cat)
    assert (
        on.walls_policy == DEFAULT_WALLS_POLICY
        and on.policy_specs == [DEFAULT_WALLS_POLICY] * 3
        and on.walls_note is None
    )
    off = Sandbox(
        load_scenario("doorway"),
        catalog=cat,
        walls_policy=build_parser().parse_args(["serve", "--walls-policy", "none"]).walls_policy,
    )
    # Off: the plain default everywhere, and never the generalist (the newest hamron* checkpoint here).
    assert off.walls_policy is None and off.policy_specs == ["hamron_tiny"] * 3 and off.walls_note is None
    assert Sandbox(load_scenario("paper_default"), catalog=cat).policy_specs == ["hamron_tiny"] * 3
