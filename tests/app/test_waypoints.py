"""Global waypoints in the sandbox: a policy trained with them brings the planner, the Global
waypoints toggle turns it on for any policy, and the scene draws every robot's path and
waypoint (no browser: handles keep their state)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hamron_app import editor
from hamron_app.scene import HIDDEN_Z, Z_PATH

from hamron.palette import OTHER_ROBOT, ROBOT
from hamron.sim.planner import BLOCKED, blocked_grid
from hamron.sim.scenario import load_scenario
from tests.helpers import save_network_checkpoint

from .test_scene_bytes import arrays, changed


@pytest.fixture
def waypoint_checkpoint(workspace):
    """``checkpoints/wp``: an untrained HAMRON network whose training scenario (doorway) had
    the planner on, with a lookahead of its own."""
    doorway = load_scenario("doorway")
    trained = doorway.with_planner(doorway.sim.planner.model_copy(update={"enabled": True, "lookahead": 1.0}))
    save_network_checkpoint(workspace / "checkpoints" / "wp", "hamron", trained)
    return "wp"


def assert_paths_lead_from_robots_to_goals(sb):
    pl, st = sb.state.plans, sb.state
    for r in range(sb.sim.R):
        k = int(pl.count[0, r])
        assert k >= 2
        np.testing.assert_allclose(pl.path[0, r, k - 1], st.robot_goal[0, r], atol=1e-9)


def test_a_waypoint_checkpoint_runs_with_the_planner_whatever_the_file_says(make_client, waypoint_checkpoint):
    c = make_client("doorway", policy=waypoint_checkpoint)
    sb = c.app.state.sandbox
    assert not sb.scenario.sim.planner.enabled  # the scenario as the user has it
    assert sb.sim.cfg.planner.enabled and sb.sim.cfg.planner.lookahead == 1.0  # the checkpoint's planner
    assert sb.state.plans is not None
    assert_paths_lead_from_robots_to_goals(sb)
    # The robots' observed goal is the waypoint, 1 m of path ahead (the checkpoint's lookahead, not the default 1.5 m).
    st = sb.state
    d = np.linalg.norm(st.plans.waypoint[0] - st.robot_pos[0], axis=1)
    assert (d <= 1.0 + 1e-9).all() and d.max() > 0.9, d
    rel = st.plans.waypoint[0] - st.robot_pos[0]
    cy, sy = np.cos(st.robot_yaw[0]), np.sin(st.robot_yaw[0])
    np.testing.assert_allclose(sb.obs.state[0, :, 0], cy * rel[:, 0] + sy * rel[:, 1], atol=1e-5)
    s = c.get("/api/state").json()
    assert s["waypoints"] and not s["waypoints_requested"] and s["waypoints_policy"] == waypoint_checkpoint
    # ORCA for every robot: nothing brings the planner any more.
    assert c.post("/api/policy", json={"robot": "all", "policy": "orca"}).status_code == 200
    assert sb.state.plans is None and not sb.sim.cfg.planner.enabled
    assert c.get("/api/state").json()["waypoints_policy"] is None
    # One robot on the checkpoint is enough: the planner is a setting of the whole simulator.
    assert c.post("/api/policy", json={"robot": 1, "policy": waypoint_checkpoint}).status_code == 200
    assert sb.state.plans is not None and sb.planner_policy() == waypoint_checkpoint
    # Play a few steps: the paths are followed, the waypoint stays on the path.
    c.post("/api/sim/step", json={"steps": 5})
    assert sb.state.plans is not None and int(sb.state.t[0]) == 5


def test_an_edit_plans_again_on_the_new_map_and_saves_no_planner(make_client, waypoint_checkpoint, scenario_dir):
    c = make_client("doorway", policy=waypoint_checkpoint)
    sb = c.app.state.sandbox
    before = sb.state.plans.grid[0].copy()
    # Close the door: a wall across the doorway (x = 0, |y| < 0.6).
    sb.edit(lambda sc: editor.add_wall(sc, (0.0, -0.7), (0.0, 0.7)))
    pl, cfg = sb.state.plans, sb.sim.cfg
    assert pl is not None and cfg.planner.enabled
    half = sb.scenario.arena_size / 2
    n = pl.grid.shape[1]
    door = int((0.0 + half) / cfg.planner.resolution), int((0.0 + half) / cfg.planner.resolution)  # (row, col) of the origin
    assert before[door] != BLOCKED and pl.grid[0][door] == BLOCKED  # the new grid has the wall
    expect = blocked_grid(sb.sim.static_map(sb.state, 0), half, cfg.planner.resolution, cfg.robot.radius + cfg.planner.clearance, cfg.planner.comfort)
    np.testing.assert_array_equal(pl.grid[0], expect)
    assert pl.grid.shape == (1, n, n)
    assert_paths_lead_from_robots_to_goals(sb)
    # The live scenario and what is saved of it keep the file's setting.
    assert not sb.scenario.sim.planner.enabled
    c.app.state.gui.save("closed_door")
    assert '"planner"' not in (scenario_dir / "closed_door.json").read_text()


def test_the_toggle_turns_the_planner_on_and_off_for_orca(make_client):
    c = make_client("doorway", policy="orca")
    sb, gui = c.app.state.sandbox, c.app.state.gui
    assert sb.state.plans is None and not c.get("/api/state").json()["waypoints"]
    c.post("/api/sim/step", json={"steps": 3})
    start = sb.initial_state.robot_pos[0].copy()
    s = c.post("/api/sim/settings", json={"waypoints": True}).json()
    assert s["waypoints"] and s["waypoints_requested"] and s["waypoints_policy"] is None
    assert sb.state.plans is not None and int(sb.state.t[0]) == 0  # restarted, same seed: the same robots
    np.testing.assert_allclose(sb.state.robot_pos[0], start)
    assert_paths_lead_from_robots_to_goals(sb)
    # ORCA steers at the waypoint: its observed goal is the waypoint in the robot frame.
    st, obs = sb.state, sb.obs
    rel = st.plans.waypoint[0] - st.robot_pos[0]
    cy, sy = np.cos(st.robot_yaw[0]), np.sin(st.robot_yaw[0])
    np.testing.assert_allclose(obs.state[0, :, 0], cy * rel[:, 0] + sy * rel[:, 1], atol=1e-5)
    assert gui.waypoints.value and "on" in gui.waypoints_md.content
    c.post("/api/sim/settings", json={"waypoints": False})
    assert sb.state.plans is None and not gui.waypoints.value
    np.testing.assert_allclose(sb.state.robot_pos[0], start)


def test_the_gui_says_when_a_policy_forces_waypoints_on(make_client, waypoint_checkpoint):
    c = make_client("doorway", policy=waypoint_checkpoint)
    sb, gui = c.app.state.sandbox, c.app.state.gui
    assert not gui.waypoints.value  # the toggle is the user's; the policy turns them on anyway
    assert waypoint_checkpoint in gui.waypoints_md.content and "trained with" in gui.waypoints_md.content
    sb.set_waypoints(False)  # the toggle off: still on
    assert sb.state.plans is not None
    sb.set_policy(None, "orca")
    assert gui.waypoints_md.content == "" and sb.state.plans is None


# ---------------------------------------------------------------------------- the overlay
def path_nodes(scene):
    return scene.h["paths"], scene.h["waypoints"]


def test_the_overlay_draws_every_path_and_waypoint_and_sends_paths_only_when_they_change(make_client):
    c = make_client("doorway", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    assert "paths" not in scene.h and scene.server.scene.get_handle_by_name("/overlay/paths") is None  # no planner, no nodes
    sb.set_waypoints(True)
    paths, marks = path_nodes(scene)
    pl, R = sb.state.plans, sb.sim.R
    counts = pl.count[0]
    assert paths.points.shape == (int((counts - 1).sum()), 2, 3)  # every robot's count - 1 legs
    k = 0
    for r in range(R):
        legs = int(counts[r]) - 1
        np.testing.assert_allclose(paths.points[k : k + legs, 0, :2], pl.path[0, r, :legs], atol=1e-6)
        np.testing.assert_allclose(paths.points[k : k + legs, 1, :2], pl.path[0, r, 1 : legs + 1], atol=1e-6)
        colour = ROBOT if r == sb.selected else OTHER_ROBOT
        assert (paths.colors[k : k + legs] == colour).all()
        k += legs
    assert np.allclose(paths.points[..., 2], Z_PATH)
    assert marks.batched_positions.shape == (R, 3)
    np.testing.assert_allclose(marks.batched_positions[:, :2], pl.waypoint[0], atol=1e-6)
    # A tick: the waypoints move, the paths are not sent again (unless a robot got a new one or left).
    quiet = 0
    for _ in range(4):
        before, old, was_active = arrays(scene), sb.state.plans, sb.state.robot_active[0].copy()
        c.post("/api/sim/step", json={"steps": 1})
        new = sb.state.plans
        diff = changed(before, arrays(scene))
        assert ("/overlay/waypoints", "batched_positions") in diff
        if np.array_equal(old.path, new.path) and np.array_equal(old.count, new.count) and (sb.state.robot_active[0] == was_active).all():
            assert not [key for key in diff if key[0] == "/overlay/paths"], diff
            quiet += 1
    assert quiet >= 1
    # A redraw of the same frame sends nothing for either node.
    before = arrays(scene)
    scene.update(scene.last)
    assert not [key for key in changed(before, arrays(scene)) if key[0] in ("/overlay/paths", "/overlay/waypoints")]
    # Toggled off: the nodes are gone from the scene; on again, they come back.
    scene.set_overlays(paths=False)
    assert "paths" not in scene.h and scene.server.scene.get_handle_by_name("/overlay/paths") is None
    assert scene.server.scene.get_handle_by_name("/overlay/waypoints") is None
    scene.set_overlays(paths=True)
    assert path_nodes(scene)[0].points.shape[0] >= 1


def test_a_finished_robot_has_no_path_or_waypoint_drawn(make_client):
    c = make_client("doorway", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    sb.set_waypoints(True)
    snap = sb.snapshot()
    gone = snap.robot_active.copy()
    gone[0] = False
    scene.update(dataclasses.replace(snap, robot_active=gone))
    paths, marks = path_nodes(scene)
    assert paths.points.shape[0] == int((snap.path_count[1:] - 1).sum())
    assert marks.batched_positions[0, 2] == HIDDEN_Z and (marks.batched_scales[0] == 0).all()
    scene.update(dataclasses.replace(snap, robot_active=np.zeros_like(gone)))
    assert paths.points.shape == (1, 2, 3) and (paths.points[..., 2] == HIDDEN_Z).all()  # one collapsed segment


# ------------------------------------------------------------------------------- the walls
def test_zero_length_wall_rows_are_not_drawn_and_new_walls_are_sent(make_client):
    c = make_client("doorway", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    snap = sb.snapshot()
    W = snap.n_walls  # 4 borders and the doorway's 2
    walls = scene.h["walls"]
    assert walls.batched_positions.shape == (W, 3)
    # A layout with padding rows: two zero-length walls far outside the arena, one at the origin.
    pad = np.array([[1e6, 1e6, 1e6, 1e6], [1e6, 1e6, 1e6, 1e6], [0.0, 0.0, 0.0, 0.0]])
    padded = np.concatenate([snap.walls[:W], pad, snap.walls[W:]])
    scene.update(dataclasses.replace(snap, walls=padded, n_walls=W + 3))
    walls2 = scene.h["walls"]
    assert walls2.batched_positions.shape == (W, 3)  # the padding is not drawn
    np.testing.assert_allclose(walls2.batched_positions, walls.batched_positions)
    assert np.abs(walls2.batched_positions).max() < sb.scenario.arena_size
    # The same walls again: nothing rebuilt, nothing sent.
    before = arrays(scene)
    scene.update(dataclasses.replace(snap, walls=padded, n_walls=W + 3))
    assert scene.h["walls"] is walls2 and not [k for k in changed(before, arrays(scene)) if k[0] == "/world/walls"]
    # Another layout on reset (a wall moved, one of the padding rows used): the walls are sent again.
    moved = padded.copy()
    moved[W] = (2.0, -1.0, 2.0, 1.0)
    scene.update(dataclasses.replace(snap, walls=moved, n_walls=W + 3))
    walls3 = scene.h["walls"]
    assert walls3 is not walls2 and walls3.batched_positions.shape == (W + 1, 3)
    np.testing.assert_allclose(walls3.batched_positions[W], (2.0, 0.0, 0.25), atol=1e-6)
    # Only padding (no wall at all): one collapsed instance.
    scene.update(dataclasses.replace(snap, walls=pad, n_walls=3))
    assert (scene.h["walls"].batched_scales == 0).all()


def test_a_run_trained_with_waypoints_brings_them(tmp_path):
    """``run:NAME`` policies read the planner from the run's policy.pt as checkpoints do."""
    from hamron_app.run_policy import load_run_policy

    doorway = load_scenario("doorway")
    save_network_checkpoint(tmp_path / "plain", "hamron", doorway)
    save_network_checkpoint(tmp_path / "wp", "hamron", doorway.with_planner(doorway.sim.planner.model_copy(update={"enabled": True})))
    assert load_run_policy(tmp_path / "plain" / "policy.pt", doorway.sim, "run:plain")[0].planner is None
    policy, _ = load_run_policy(tmp_path / "wp" / "policy.pt", doorway.sim, "run:wp")
    assert policy.planner is not None and policy.planner.enabled


def test_procedural_layouts_redraw_their_walls_and_paths_on_reset(make_client):
    """procedural draws another wall layout at every reset (its unused rows zero-length, far
    outside the arena) and turns the planner on in its file: each reset sends the new walls,
    without the padding, and the new paths."""
    c = make_client("procedural", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    assert sb.state.plans is not None and sb.planner_policy() is None
    assert "scenario file" in c.app.state.gui.waypoints_md.content
    drawn_counts = set()
    for seed in range(4):
        c.post("/api/sim/reset", json={"seed": seed})
        w = sb.state.walls[0, : sb.sim.n_walls]
        real = w[np.linalg.norm(w[:, 2:] - w[:, :2], axis=1) > 0]
        node = scene.h["walls"]
        assert node.batched_positions.shape == (len(real), 3)
        np.testing.assert_allclose(node.batched_positions[:, :2], (real[:, :2] + real[:, 2:]) / 2, atol=1e-5)
        assert len(c.get("/api/state").json()["walls"]) == len(real)
        pl = sb.state.plans
        assert scene.h["paths"].points.shape[0] == int((pl.count[0] - 1).sum())
        drawn_counts.add(len(real))
    assert len(drawn_counts) > 1, "the layouts drawn all had the same number of walls"


def test_a_sandbox_recording_draws_the_paths_and_waypoints(make_client, workspace, monkeypatch, tmp_path):
    from hamron.recording.layout import episode_prefix
    from hamron.recording.reader import entity_paths
    from tests.helpers import private_xdg_dirs

    private_xdg_dirs(tmp_path, monkeypatch)
    c = make_client("doorway", policy="orca")
    c.post("/api/sim/settings", json={"waypoints": True})
    assert c.post("/api/recording/start", json={"name": "wp"}).status_code == 201
    c.post("/api/sim/step", json={"steps": 3})
    c.post("/api/recording/stop")
    paths = entity_paths(workspace / "recordings" / "wp.rrd")
    episode = episode_prefix(c.app.state.sandbox.episode)
    assert {f"{episode}/paths", f"{episode}/waypoints"} <= set(paths), sorted(paths)[:30]
