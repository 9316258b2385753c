"""What the viser scene holds, checked against the simulator (no browser: handles keep their state)."""

from __future__ import annotations

import numpy as np
import pytest
from hamron_app.scene import FADED

from hamron.palette import ARRIVED, COLLIDED, TIMED_OUT
from hamron.policy.checkpoint import load_checkpoint_policy
from hamron.policy.learned import LearnedPolicy
from hamron.sim.lidar import lidar_points
from hamron.sim.observation import node_trajectory
from hamron.sim.scenario import Scenario, save_scenario
from tests.helpers import save_network_checkpoint

from .conftest import free_spot, ray_to, small_scenario


@pytest.fixture
def small_dir(scenario_dir):
    save_scenario(small_scenario(), scenario_dir)
    return scenario_dir


def world(c):
    app = c.app
    return app.state.sandbox, app.state.scene


def test_lidar_handle_holds_one_segment_per_ray_ending_at_the_ranges(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = world(c)
    c.post("/api/sim/step", json={"steps": 3})
    rays = scene.h["lidar_rays"].points
    sel = sb.selected
    n = len(sb.sim.ray_angles)
    assert rays.shape == (n, 2, 3)
    st, obs = sb.state, sb.obs
    ends = lidar_points(st.robot_pos[0, sel], st.robot_yaw[0, sel], obs.lidar[0, sel], sb.sim.ray_angles)
    np.testing.assert_allclose(rays[:, 1, :2], ends, atol=1e-4)
    np.testing.assert_allclose(rays[:, 0, :2], np.broadcast_to(st.robot_pos[0, sel], (n, 2)), atol=1e-5)
    # The ranges are the simulator's: segment lengths equal obs.lidar, and some rays hit something.
    lengths = np.linalg.norm(rays[:, 1, :2] - rays[:, 0, :2], axis=1)
    np.testing.assert_allclose(lengths, obs.lidar[0, sel], atol=1e-4)
    assert (obs.lidar[0, sel] < sb.sim.cfg.lidar.max_range).any()
    # Selecting another robot draws its rays; "all robots" draws every robot's.
    c.post("/api/sim/settings", json={"selected": 2})
    ends2 = lidar_points(st.robot_pos[0, 2], st.robot_yaw[0, 2], obs.lidar[0, 2], sb.sim.ray_angles)
    np.testing.assert_allclose(scene.h["lidar_rays"].points[:, 1, :2], ends2, atol=1e-4)
    scene.set_overlays(all_robots=True)
    allr = scene.h["lidar_rays"].points
    assert allr.shape == (3 * n, 2, 3)
    ends_all = lidar_points(st.robot_pos[0], st.robot_yaw[0], obs.lidar[0], sb.sim.ray_angles).reshape(-1, 2)
    np.testing.assert_allclose(allr[:, 1, :2], ends_all, atol=1e-4)
    # Hit points instead of rays: only the hits are above the ground.
    scene.set_overlays(lidar_hits=True)
    pts = scene.h["lidar_hits"].points
    hit = obs.lidar[0].reshape(-1) < sb.sim.cfg.lidar.max_range - 1e-6
    np.testing.assert_allclose(pts[hit, :2], ends_all[hit], atol=2e-2)  # float16 on the wire
    assert (pts[hit, 2] > 0).all() and (pts[~hit, 2] < 0).all()


def test_scene_updates_in_place(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = world(c)
    handles = dict(scene.h)
    c.post("/api/sim/step", json={"steps": 5})
    assert all(scene.h[k] is h for k, h in handles.items())
    np.testing.assert_allclose(scene.h["robots"].batched_positions[:, :2], sb.state.robot_pos[0], atol=1e-5)
    np.testing.assert_allclose(scene.h["humans"].batched_positions[:, :2], sb.state.human_pos[0], atol=1e-5)
    trails = np.concatenate([h.points for h in scene.h["trails"]])  # the ring's nodes
    assert (trails[:, :, 2] > 0).sum() >= 2 * 5 * (sb.sim.R + sb.sim.H) - 2  # 5 segments per moving body


def test_checkpoint_fixture_loads():
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from .conftest import make_checkpoint

    with TemporaryDirectory() as d:
        path = make_checkpoint(Path(d) / "hamron_x", small_scenario())
        pol = load_checkpoint_policy(path.parent, small_scenario().sim)
    assert isinstance(pol, LearnedPolicy)


def test_attention_edges_equal_the_policys_keep_mask(make_client, small_dir, checkpoint_dir):
    c = make_client("small")
    sb, scene = world(c)
    scene.set_overlays(all_robots=True)
    c.post("/api/sim/step", json={"steps": 3})
    pol = sb.policies["hamron_tiny"]
    assert isinstance(pol, LearnedPolicy)
    R, N = sb.sim.R, sb.sim.N
    keep, att = pol.last_keep, pol.last_attention  # [R, N]: the policy acted on the shown state
    mask = sb.obs.mask[0]
    assert keep.shape == (R, N)
    e = scene.h["edges"]
    opac = e.batched_opacities.reshape(R, N - 1)
    scale = e.batched_scales.reshape(R, N - 1, 3)
    kept = (keep[:, 1:] > 0.5) & mask[:, 1:]
    dropped = (keep[:, 1:] < 0.5) & mask[:, 1:]
    assert kept.any() and dropped.any(), "the tiny net should keep some edges and drop others"
    np.testing.assert_array_equal(opac == 1.0, kept)
    np.testing.assert_array_equal((opac > 0) & (opac < 1), dropped)
    assert (scale[~mask[:, 1:]] == 0).all()
    # Each kept edge joins the robot and the node's entity, and is wider where attention is higher.
    kind, index = sb.node_kind, sb.node_index
    pos = e.batched_positions.reshape(R, N - 1, 3)
    for i, n in zip(*np.nonzero(kept), strict=True):
        k, j = kind[i, n + 1], index[i, n + 1]
        other = sb.state.human_pos[0, j] if k == 2 else sb.state.robot_pos[0, j]
        np.testing.assert_allclose(pos[i, n, :2], (sb.state.robot_pos[0, i] + other) / 2, atol=1e-5)
        np.testing.assert_allclose(scale[i, n, 0], np.linalg.norm(other - sb.state.robot_pos[0, i]), atol=1e-4)
    for i in range(R):
        ks = np.flatnonzero(kept[i])
        if len(ks) >= 2:
            order = np.argsort(att[i, 1:][ks])
            assert np.all(np.diff(scale[i, ks[order], 1]) >= -1e-6)
    # Hiding the dropped edges; edges only for robots running a learned policy.
    scene.set_overlays(hide_dropped=True)
    opac = e.batched_opacities.reshape(R, N - 1)
    np.testing.assert_array_equal(opac > 0, kept)
    c.post("/api/policy", json={"robot": 0, "policy": "orca"})
    opac = e.batched_opacities.reshape(R, N - 1)
    assert (opac[0] == 0).all() and (opac[1:] == 1.0).sum() > 0


def test_predicted_trajectories_start_at_the_detected_entities(make_client, small_dir):
    c = make_client("small", policy="straight")
    sb, scene = world(c)
    c.post("/api/sim/step", json={"steps": 2})
    sel = sb.selected
    H = sb.sim.cfg.detection.horizon
    mask = sb.obs.mask[0, sel]
    assert mask[1:].any()
    seen = np.flatnonzero(mask[1:]) + 1
    seg = scene.h["pred"].points.reshape(len(seen), H, 2, 3)  # the seen nodes only, in node order
    traj = node_trajectory(sb.obs.nodes[0, sel])  # [N, H+1, 2] robot frame
    st = sb.state
    for row, n in enumerate(seen):
        k, j = sb.node_kind[sel, n], sb.node_index[sel, n]
        truth = st.human_pos[0, j] if k == 2 else st.robot_pos[0, j]
        np.testing.assert_allclose(seg[row, 0, 0, :2], truth, atol=1e-4)  # p0: where it is now
        # Consecutive segments join, and each step is one dt of the estimated velocity.
        np.testing.assert_allclose(seg[row, 1:, 0], seg[row, :-1, 1], atol=1e-5)
        step = np.linalg.norm(traj[n, 1] - traj[n, 0])
        np.testing.assert_allclose(np.linalg.norm(seg[row, :, 1, :2] - seg[row, :, 0, :2], axis=1), step, atol=1e-4)
    assert (seg[..., 2] > 0).all()
    assert scene.h["pred"].colors.shape == seg.reshape(-1, 2, 3).shape


def three_endings() -> Scenario:
    """Robots on straight lines that end three ways: robot 0 arrives, robot 1 runs into
    obstacle 0, robot 2 is still on its way when the episode's 45 steps are up."""
    d = small_scenario("three_endings", humans=0).model_dump(mode="json")
    d["robots"]["fixed"] = [
        {"start": [-4.5, -4.5], "goal": [4.5, -4.5]},
        {"start": [-4.5, 3.0], "goal": [4.5, 3.0]},
        {"start": [-5.0, 5.0], "goal": [5.0, -3.0]},
    ]
    d["sim"]["max_steps"] = 45
    return Scenario.model_validate(d)


def test_finished_robots_are_frozen_and_coloured(make_client, scenario_dir):
    save_scenario(three_endings(), scenario_dir)
    c = make_client("three_endings", policy="straight")
    sb, scene = world(c)
    where_finished: dict[int, list[float]] = {}
    s = c.get("/api/state").json()
    while not s["metrics"]["episode_over"]:
        s = c.post("/api/sim/step").json()
        for i, rb in enumerate(s["robots"]):
            if rb["status"] != "running":
                where_finished.setdefault(i, rb["position"])
                assert rb["position"] == where_finished[i], f"robot {i} moved after it finished"
    assert [rb["status"] for rb in s["robots"]] == ["arrived", "collided (obstacle)", "timeout"]
    arrived, collided, timed_out = s["robots"]
    colors, opacities = scene.h["robots"].batched_colors, scene.h["robots"].batched_opacities
    assert tuple(colors[0]) == ARRIVED and opacities[0] == pytest.approx(FADED) and not arrived["active"]
    assert np.linalg.norm(np.array(arrived["position"]) - np.array(arrived["goal"])) < 0.6
    assert tuple(colors[1]) == COLLIDED and opacities[1] == pytest.approx(FADED) and not collided["active"]
    assert tuple(colors[2]) == TIMED_OUT and s["metrics"]["t"] == sb.sim.cfg.max_steps


# ------------------------------------------------------------------------------- editor
def test_click_places_an_obstacle_in_the_simulator(make_client):
    c = make_client("paper_default", policy="orca")
    sb, scene = world(c)
    tools = c.app.state.gui.tools
    tools.set_tool("obstacle")
    assert sb.scenario.obstacles.random.count == 0  # the draw became fixed entities
    x, y = free_spot(c.get("/api/state").json(), tools.radius)
    n0 = sb.sim.O
    tools.on_click(ray_to(x, y))
    assert sb.sim.O == n0 + 1
    np.testing.assert_allclose(sb.state.obstacles[0, -1], (x, y, tools.radius), atol=1e-3)
    np.testing.assert_allclose(scene.h["obstacles"].batched_positions[-1, :2], (x, y), atol=1e-3)
    # The same spot again overlaps: refused with a message, the world unchanged.
    before = sb.state.obstacles.copy()
    tools.on_click(ray_to(x + 0.05, y))
    assert "refused" in tools.last_message and "overlaps" in tools.last_message
    assert "Refused" in c.app.state.gui.editor_md.content
    np.testing.assert_array_equal(sb.state.obstacles, before)
    tools.on_click(ray_to(30.0, 0.0))  # outside the arena
    assert "outside the arena" in tools.last_message
    np.testing.assert_array_equal(sb.state.obstacles, before)
    # A ray that never meets the ground does nothing.
    class Up:
        ray_origin, ray_direction, client = (0, 0, 5), (0, 0, 1), None

    tools.on_click(Up())
    np.testing.assert_array_equal(sb.state.obstacles, before)


def test_two_click_tools_select_drag_delete(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = world(c)
    tools = c.app.state.gui.tools
    tools.set_tool("robot")
    tools.on_click(ray_to(-4.5, 4.5))
    assert sb.sim.R == 3 and tools.pending == (-4.5, 4.5)
    tools.on_click(ray_to(4.5, -4.5))
    assert sb.sim.R == 4 and scene.h["robots"].batched_positions.shape == (4, 3)
    np.testing.assert_allclose(sb.state.robot_goal[0, 3], (4.5, -4.5))
    tools.set_tool("human")
    tools.on_click(ray_to(0.0, 3.0))  # inside obstacle 0: refused at the first click
    assert "inside" in tools.last_message and tools.pending is None
    tools.on_click(ray_to(3.0, 1.0))
    tools.on_click(ray_to(-3.0, 1.0))
    assert sb.sim.H == 5
    tools.set_tool("wall")
    tools.on_click(ray_to(-1.0, 5.0))
    tools.on_click(ray_to(1.0, 5.0))
    assert sb.sim.W == 5
    np.testing.assert_allclose(sb.state.walls[0, 4], (-1.0, 5.0, 1.0, 5.0))
    # A wall through a robot is refused.
    tools.on_click(ray_to(-4.5, -4.0))
    tools.on_click(ray_to(-4.5, -2.0))
    assert "refused" in tools.last_message and sb.sim.W == 5
    # Select the obstacle at (2, -3.5), drag it, delete it.
    tools.set_tool("select")
    tools.on_click(ray_to(2.1, -3.4))
    assert tools.selected == ("obstacle", 1)
    gizmo = c.app.state.viser.scene.get_handle_by_name("/editor/gizmo")
    assert gizmo is not None and tuple(gizmo.position[:2]) == pytest.approx((2.0, -3.5))
    class Drag:  # what the gizmo reports while it is dragged, then on release
        def __init__(self, phase, xy):
            self.phase, self.client = phase, None
            self.target = type("T", (), {"position": np.array([*xy, 0.6])})()

    tools.on_gizmo(Drag("update", (3.0, -4.0)))
    np.testing.assert_allclose(sb.state.obstacles[0, 1], (2.0, -3.5, 0.4))  # not yet
    tools.on_gizmo(Drag("end", (3.0, -4.0)))
    np.testing.assert_allclose(sb.state.obstacles[0, 1], (3.0, -4.0, 0.4))
    assert tuple(gizmo.position[:2]) == pytest.approx((3.0, -4.0))
    assert not tools.move_selected(0.2, 3.0)  # onto obstacle 0: refused, stays
    np.testing.assert_allclose(sb.state.obstacles[0, 1], (3.0, -4.0, 0.4))
    assert tools.delete_selected() and sb.sim.O == 1
    # A robot's goal can be dragged too; clicking a robot selects it for the overlays.
    tools.on_click(ray_to(4.5, 2.9))
    assert tools.selected == ("robot_goal", 0) and sb.selected == 0
    assert tools.move_selected(4.0, 1.5)
    np.testing.assert_allclose(sb.state.robot_goal[0, 0], (4.0, 1.5))
    tools.clear()
    assert (sb.sim.O, sb.sim.H, sb.sim.R, sb.sim.W) == (0, 0, 1, 4)
    tools.randomise(seed=3)
    assert (sb.sim.O, sb.sim.H, sb.sim.R) == (2, 4, 3)  # the small scenario's counts, drawn anew


def test_gui_save_refuses_bad_names_and_shipped_ones(make_client, scenario_dir):
    c = make_client("paper_default", policy="orca")
    gui = c.app.state.gui
    gui.save("../evil")
    assert "Refused" in gui.file_md.content and not list(scenario_dir.parent.glob("evil*"))
    gui.save("paper_default", confirmed=True)  # shipped: read-only even when confirmed
    assert "Refused" in gui.file_md.content and "read-only" in gui.file_md.content
    assert list(scenario_dir.iterdir()) == []
    gui.tools.set_tool("obstacle")
    gui.save("my_edit")
    saved = c.get("/api/scenarios/my_edit").json()
    assert saved["obstacles"]["fixed"] and saved["name"] == "my_edit"
    assert "my_edit" in gui.load_dd.options


@pytest.mark.parametrize("arch", ["lidar_nav", "height"])
def test_the_baselines_run_in_the_sandbox_and_height_draws_its_attention(arch, make_client, small_dir, workspace):
    """A LiDAR-Nav or HEIGHT checkpoint is a policy like HAMRON's: listed, chosen, acting; HEIGHT's
    robot-human attention is drawn as edges to what it detects, LiDAR-Nav (no nodes) draws none."""
    save_network_checkpoint(workspace / "checkpoints" / f"{arch}_tiny", arch, small_scenario())
    c = make_client("small")
    assert f"{arch}_tiny" in c.get("/api/policies").json()["policies"]
    assert c.post("/api/policy", json={"robot": "all", "policy": f"{arch}_tiny"}).status_code == 200
    sb, scene = world(c)
    scene.set_overlays(all_robots=True)
    before = sb.state.robot_pos.copy()
    c.post("/api/sim/step", json={"steps": 3})
    assert not np.allclose(sb.state.robot_pos, before)
    pol = sb.policies[f"{arch}_tiny"]
    assert isinstance(pol, LearnedPolicy) and pol.name.startswith(f"{arch}:")
    R, N = sb.sim.R, sb.sim.N
    opac = scene.h["edges"].batched_opacities.reshape(R, N - 1)
    mask = sb.obs.mask[0][:, 1:]
    if arch == "lidar_nav":
        assert pol.last_attention is None and not sb.learned.any()
        assert (scene.h["edges"].batched_scales == 0).all()  # nothing drawn
    else:
        assert sb.learned.all() and mask.any()
        np.testing.assert_array_equal(opac == 1.0, mask)  # every detected node is attended
        np.testing.assert_allclose(pol.last_attention[:, 1:].sum(-1)[mask.any(-1)], 1.0, atol=1e-5)
