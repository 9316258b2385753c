"""What a tick sends to a browser: viser sends a whole array whenever any element of it changes,
so the scene's arrays are laid out to change little (no browser: handles keep their state)."""

from __future__ import annotations

import numpy as np
import pytest
from hamron_app.geometry import wedge_outline, yaw_wxyz
from hamron_app.sandbox import TRAIL_LENGTH
from hamron_app.scene import FOV1_ARCS, FOV2_ARCS

from hamron.palette import HUMAN_TRAIL, ROBOT_TRAIL
from hamron.sim.scenario import save_scenario

from .conftest import small_scenario

ARRAYS = ("points", "colors", "batched_positions", "batched_wxyzs", "batched_scales", "batched_colors", "batched_opacities")


@pytest.fixture
def small_dir(scenario_dir):
    save_scenario(small_scenario(), scenario_dir)
    return scenario_dir


def handles(scene) -> dict[str, object]:
    """Every node the scene drew, by name (the FoV outlines under their frames too)."""
    out = {}
    for v in scene.h.values():
        for h in v if isinstance(v, list) else [v]:
            out[h.name] = h
    for name in [n for n in out if n.startswith("/overlay/fov/")]:
        for child in ("fov1", "fov2"):
            h = scene.server.scene.get_handle_by_name(f"{name}/{child}")
            if h is not None:
                out[h.name] = h
    return out


def arrays(scene) -> dict[tuple[str, str], np.ndarray]:
    """A copy of every array prop of every node: what viser would send if it changed."""
    out = {}
    for name, h in handles(scene).items():
        for prop in ARRAYS:
            v = getattr(h, prop, None)
            if isinstance(v, np.ndarray):
                out[name, prop] = v.copy()
    return out


def changed(before, after) -> dict[tuple[str, str], int]:
    """Bytes of each array that differs between two :func:`arrays` copies."""
    return {k: v.nbytes for k, v in after.items() if k not in before or before[k].shape != v.shape or not np.array_equal(before[k], v)}


def test_a_tick_sends_one_trail_slot_and_no_fov_outline(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    scene.set_overlays(fov2=True)
    c.post("/api/sim/step", json={"steps": 3})
    before = arrays(scene)
    c.post("/api/sim/step", json={"steps": 1})
    diff = changed(before, arrays(scene))
    trail_slots = {name for name, prop in diff if name.startswith("/overlay/trails/")}
    assert len(trail_slots) == 1, trail_slots  # the newest segment of every body, in one slot
    assert not [k for k in diff if k[0].startswith("/overlay/fov/")], "the wedge outlines are fixed in the robot's frame"
    # Bound computed from the array sizes: the old layout re-sent every trail segment, every
    # FoV outline segment and every attention edge of every robot each tick; this tick sends
    # less than half of that alone.
    R, H, N = sb.sim.R, sb.sim.H, sb.sim.N
    old_trails = (TRAIL_LENGTH - 1) * (R + H) * 2 * 3 * 4
    old_fov = (FOV1_ARCS + 2 + FOV2_ARCS + 2) * 2 * 3 * 4
    old_edges = R * (N - 1) * (3 + 4 + 3) * 4
    sent = sum(diff.values())
    lidar = sum(b for k, b in diff.items() if k[0] == "/overlay/lidar_rays")
    assert sent - lidar < (old_trails + old_fov + old_edges) / 2, diff


def test_a_redraw_of_the_same_frame_sends_nothing(make_client, small_dir):
    c = make_client("small", policy="orca")
    scene = c.app.state.scene
    c.post("/api/sim/step", json={"steps": 4})
    server = c.app.state.viser
    quiet = server.get_scene_serializer()
    quiet_size = len(quiet.serialize())
    again = server.get_scene_serializer()
    scene.update(scene.last)  # the same world: every array equal, no pose moved
    assert len(again.serialize()) == quiet_size


def test_fov_frames_follow_the_shown_robots(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    scene.set_overlays(fov2=True)
    c.post("/api/sim/step", json={"steps": 2})
    st, cfg = sb.state, sb.sim.cfg
    frames = scene.h["fov"]
    assert len(frames) == 1
    sel = sb.selected
    np.testing.assert_allclose(frames[0].position[:2], st.robot_pos[0, sel], atol=1e-6)
    np.testing.assert_allclose(frames[0].wxyz, yaw_wxyz(st.robot_yaw[0, sel : sel + 1])[0], atol=1e-6)
    fov1 = scene.server.scene.get_handle_by_name(f"{frames[0].name}/fov1")
    np.testing.assert_allclose(fov1.points, wedge_outline(np.deg2rad(cfg.lidar.fov_deg), cfg.lidar.max_range, FOV1_ARCS, 0.02), atol=1e-6)
    # In the world: the wedge's arc lies at the LiDAR range around the robot.
    c_, s_ = np.cos(st.robot_yaw[0, sel]), np.sin(st.robot_yaw[0, sel])
    ends = fov1.points[:FOV1_ARCS, 1, :2] @ np.array([[c_, s_], [-s_, c_]]) + st.robot_pos[0, sel]
    np.testing.assert_allclose(np.linalg.norm(ends - st.robot_pos[0, sel], axis=1), cfg.lidar.max_range, atol=1e-4)
    assert scene.server.scene.get_handle_by_name(f"{frames[0].name}/fov2") is not None
    # All robots: a frame each, on its robot.
    scene.set_overlays(all_robots=True)
    frames = scene.h["fov"]
    assert len(frames) == sb.sim.R
    for i, f in enumerate(frames):
        np.testing.assert_allclose(f.position[:2], st.robot_pos[0, i], atol=1e-6)
    scene.set_overlays(fov1=False, fov2=False)
    assert scene.h["fov"] == []


def test_overlays_for_all_robots_draw_every_robots_edges_and_predictions(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    c.post("/api/sim/step", json={"steps": 2})
    R, N, T = sb.sim.R, sb.sim.N, sb.sim.cfg.detection.horizon
    assert len(scene.h["edges"].batched_positions) == N - 1  # the selected robot's slots only
    seen_one = int(sb.obs.mask[0, sb.selected, 1:].sum())
    assert len(scene.h["pred"].points) == seen_one * T
    scene.set_overlays(all_robots=True)
    assert len(scene.h["edges"].batched_positions) == R * (N - 1)
    seen_all = int((sb.obs.mask[0, :, 1:] & sb.state.robot_active[0][:, None]).sum())
    assert len(scene.h["pred"].points) == seen_all * T
    assert len(scene.h["lidar_rays"].points) == R * len(sb.sim.ray_angles)


def test_trail_ring_holds_the_last_segments_of_every_body(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    steps = TRAIL_LENGTH + 4  # past a full ring: old segments were overwritten
    c.post("/api/sim/step", json={"steps": steps})
    R = sb.sim.R
    seg = np.stack([h.points for h in scene.h["trails"]])  # [L-1, R+H, 2, 3]
    trail = np.concatenate([np.stack(sb.robot_trail), np.stack(sb.human_trail)], 1)  # [L, R+H, 2]
    t = int(sb.state.t[0])
    for j in range(len(trail) - 1):
        slot = (t - (len(trail) - 1) + 1 + j) % (TRAIL_LENGTH - 1)
        moved = np.linalg.norm(trail[j + 1] - trail[j], axis=1) < 2.0
        np.testing.assert_allclose(seg[slot, moved, 0, :2], trail[j, moved], atol=1e-5)
        np.testing.assert_allclose(seg[slot, moved, 1, :2], trail[j + 1, moved], atol=1e-5)
    assert (seg[..., 2] > 0).all(), "a full ring, every body moving: every slot drawn"
    cols = scene.h["trails"][0].colors
    assert (cols[:R] == ROBOT_TRAIL).all() and (cols[R:] == HUMAN_TRAIL).all()
