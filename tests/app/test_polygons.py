"""Polygon obstacles in the sandbox: the editor's box and polygon operations, the click tools,
and the scene's prism mesh (no browser: handles keep their state)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hamron_app import editor
from hamron_app.editor import EditError
from hamron_app.geometry import polygon_outlines, polygon_prisms, triangulate
from hamron_app.scene import OBSTACLE_HEIGHT

from hamron.palette import OBSTACLE
from hamron.sim.scenario import load_scenario, save_scenario

from .conftest import ray_to, small_scenario
from .test_scene_bytes import arrays, changed

L_SHAPE = [(-3.0, 0.0), (-1.0, 0.0), (-1.0, 0.5), (-2.5, 0.5), (-2.5, 2.0), (-3.0, 2.0)]  # concave, 6 corners


def test_triangulate_fills_a_concave_polygon_with_its_own_corners():
    ring = np.array(L_SHAPE)
    tris = triangulate(ring)
    assert tris.shape == (4, 3)
    a, b, c = ring[tris[:, 0]], ring[tris[:, 1]], ring[tris[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    assert (cross > 0).all()  # every triangle counter-clockwise: the top faces face up
    # The triangles cover the polygon exactly (no triangle in the notch of the L).
    union = shapely.union_all([shapely.Polygon(ring[t]) for t in tris])
    assert union.symmetric_difference(shapely.Polygon(ring)).area < 1e-9
    assert 0.5 * cross.sum() == pytest.approx(shapely.Polygon(ring).area)


def test_prisms_and_outlines_have_every_polygons_corners():
    rings = [np.array(L_SHAPE), np.array([(1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)])]
    v, f = polygon_prisms(rings, 0.6)
    assert v.shape == (2 * 6 + 2 * 4, 3)
    assert f.shape == ((6 - 2 + 2 * 6) + (4 - 2 + 2 * 4), 3)
    assert f.max() == len(v) - 1
    np.testing.assert_allclose(v[:6, :2], L_SHAPE)
    assert set(v[:, 2]) == {0.0, np.float32(0.6)}
    out = polygon_outlines(rings, 0.61)
    assert out.shape == (10, 2, 3)
    np.testing.assert_allclose(out[5, 0, :2], L_SHAPE[5])
    np.testing.assert_allclose(out[5, 1, :2], L_SHAPE[0])  # the ring closes
    assert polygon_prisms([], 0.6)[0].shape == (0, 3)


# ------------------------------------------------------------------------------ the editor
def test_add_box_and_polygon():
    sc = small_scenario()
    boxed = editor.add_box(sc, (-2.0, 2.0), (-1.0, 1.5))  # any two opposite corners
    assert sc.obstacles.polygons == []  # the input is untouched
    box = boxed.obstacles.polygons[0].box
    assert (tuple(box.center), tuple(box.size), box.yaw) == ((-1.5, 1.75), (1.0, 0.5), 0.0)
    np.testing.assert_allclose(sorted(map(tuple, boxed.polygon_vertices()[0])), [(-2.0, 1.5), (-2.0, 2.0), (-1.0, 1.5), (-1.0, 2.0)])
    poly = editor.add_polygon(boxed, L_SHAPE)
    assert [tuple(p) for p in poly.obstacles.polygons[1].polygon] == L_SHAPE
    assert poly.num_polygons == 2


def test_invalid_polygons_are_refused_whole_with_the_reason():
    sc = small_scenario()
    cases = [
        (lambda: editor.add_polygon(sc, [(-3, 1), (-1, 1), (-1, 2), (-3, 0)]), "crosses itself"),
        (lambda: editor.add_polygon(sc, [(-3, 1), (-2, 1), (-1, 1)]), "zero area"),
        (lambda: editor.add_polygon(sc, [(-3, 1), (-1, 1)]), "at least 3"),
        (lambda: editor.add_polygon(sc, [(-3, 1), (-1, 1), (-1, 1), (-2, 2)]), "repeats"),
        (lambda: editor.add_polygon(sc, [(4.0, 0.0), (6.5, 0.0), (5.0, 1.0)]), "polygon[1] (6.5, 0.0) is outside the arena"),
        (lambda: editor.add_polygon(sc, [(3.5, 2.0), (5.5, 2.0), (5.5, 4.0)]), "robots.fixed[0].goal (4.5, 3.0) is inside obstacles.polygons[0]"),
        (lambda: editor.add_box(sc, (-5.0, -3.5), (-4.0, -2.5)), "robots.fixed[0].start (-4.5, -3.0) is inside obstacles.polygons[0]"),
        (lambda: editor.add_box(sc, (5.0, 1.0), (6.5, 2.0)), "is outside the arena"),
        (lambda: editor.add_box(sc, (-2.0, 1.0), (-2.0, 2.0)), "size"),  # no width
    ]
    for fn, words in cases:
        with pytest.raises(EditError, match="refused") as info:
            fn()
        assert words in str(info.value), (words, str(info.value))
    with pytest.raises(EditError, match="random"):
        editor.add_box(load_scenario("office"), (0, 0), (1, 1))  # random boxes: convert first


def test_move_pick_and_delete_polygons():
    sc = editor.add_box(editor.add_polygon(small_scenario(), L_SHAPE), (1.5, -1.5), (2.5, -0.5))
    # The hit test: inside counts as distance 0, near the outline within the pick distance.
    assert editor.pick(sc, (-2.8, 1.8)) == ("polygon", 0)  # inside the L's arm
    assert editor.pick(sc, (-1.5, 1.2)) == ("polygon", 0)  # in the notch: 0.7 m from the L
    assert editor.pick(sc, (2.0, -1.0)) == ("polygon", 1)
    assert editor.pick(sc, (2.0, 0.0)) == ("polygon", 1)  # 0.5 m above the box
    assert editor.pick(sc, (-0.5, -3.5)) is None  # 2.8 m from the box, 1.8 m from human 0
    # Move by the centroid: every corner shifts by the same step.
    cx, cy = editor.entity_point(sc, ("polygon", 0))
    c = shapely.Polygon(L_SHAPE).centroid
    assert (cx, cy) == pytest.approx((c.x, c.y))
    moved = editor.move(sc, ("polygon", 0), (cx - 0.5, cy + 2.0))
    np.testing.assert_allclose(moved.obstacles.polygons[0].polygon, np.array(L_SHAPE) + (-0.5, 2.0), atol=1e-3)
    assert editor.entity_point(moved, ("polygon", 0)) == pytest.approx((cx - 0.5, cy + 2.0), abs=1e-3)
    boxed = editor.move(sc, ("polygon", 1), (3.0, -1.0))
    assert tuple(boxed.obstacles.polygons[1].box.center) == (3.0, -1.0)
    assert tuple(boxed.obstacles.polygons[1].box.size) == (1.0, 1.0)
    np.testing.assert_allclose(boxed.polygon_vertices()[1].min(0), (2.5, -1.5))
    with pytest.raises(EditError, match=r"moving polygon 1 .* refused: .*is inside obstacles.polygons\[1\]"):
        editor.move(sc, ("polygon", 1), (-4.5, -3.0))  # onto robot 0's start
    with pytest.raises(EditError, match="outside the arena"):
        editor.move(sc, ("polygon", 1), (5.8, 0.0))
    gone = editor.delete(sc, ("polygon", 0))
    assert gone.num_polygons == 1 and hasattr(gone.obstacles.polygons[0], "box")
    with pytest.raises(EditError, match="no entity polygon 2"):
        editor.delete(sc, ("polygon", 2))


# ------------------------------------------------------------------------------ the tools
@pytest.fixture
def small_dir(scenario_dir):
    save_scenario(small_scenario(), scenario_dir)
    return scenario_dir


def polygon_nodes(scene):
    mesh, outline = scene.h["polygons"]
    return mesh, outline


def test_box_and_polygon_tools_add_move_and_delete(make_client, small_dir):
    c = make_client("small", policy="orca")
    sb, scene, tools = c.app.state.sandbox, c.app.state.scene, c.app.state.gui.tools
    W = sb.sim.W
    tools.set_tool("box")
    tools.on_click(ray_to(-2.0, 1.0))
    assert tools.pending == (-2.0, 1.0) and sb.scenario.num_polygons == 0
    tools.on_click(ray_to(-1.0, 2.0))
    assert sb.scenario.num_polygons == 1 and sb.sim.W == W + 4  # the kernels see its 4 edges
    mesh, outline = polygon_nodes(scene)
    assert mesh.vertices.shape == (8, 3) and outline.points.shape == (4, 2, 3)
    # A box over a robot is refused with the reason; the world keeps its one box.
    tools.on_click(ray_to(-5.0, -3.5))
    tools.on_click(ray_to(-4.0, -2.5))
    assert "refused" in tools.last_message and "robots.fixed[0].start" in tools.last_message
    assert "Refused" in c.app.state.gui.editor_md.content and sb.scenario.num_polygons == 1
    tools.on_click(ray_to(7.0, 0.0))  # a corner outside the arena: refused at once
    assert "outside the arena" in tools.last_message and tools.pending is None

    # The polygon tool: corners one by one, closed by clicking near the first.
    tools.set_tool("polygon")
    for x, y in L_SHAPE[:2]:
        tools.on_click(ray_to(x - 0.5, y + 3.0))
    assert tools.close_polygon() is False and "at least 3" in tools.last_message and len(tools.corners) == 2
    tools.on_click(ray_to(9.0, 0.0))  # one corner outside: refused, the others kept
    assert "outside the arena" in tools.last_message and len(tools.corners) == 2
    for x, y in L_SHAPE[2:]:
        tools.on_click(ray_to(x - 0.5, y + 3.0))
    pending = c.app.state.viser.scene.get_handle_by_name("/editor/pending_polygon")
    assert pending is not None and pending.points.shape == (5, 2, 3)
    assert tools.click(L_SHAPE[0][0] - 0.4, L_SHAPE[0][1] + 3.1)  # near the first corner: closes
    assert sb.scenario.num_polygons == 2 and tools.corners == []
    np.testing.assert_allclose(sb.scenario.obstacles.polygons[1].polygon, np.array(L_SHAPE) + (-0.5, 3.0))
    mesh, outline = polygon_nodes(scene)
    assert mesh.vertices.shape == (8 + 12, 3) and outline.points.shape == (4 + 6, 2, 3)
    # A crossing polygon, closed with the button: refused whole, nothing added.
    for p in [(2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 0.5)]:
        tools.click(*p)
    assert not tools.close_polygon()
    assert "crosses itself" in tools.last_message and sb.scenario.num_polygons == 2 and tools.corners == []

    # Select a polygon by clicking inside it, drag it by its centroid, delete it.
    tools.set_tool("select")
    tools.click(-3.2, 4.5)  # inside the L's arm
    assert tools.selected == ("polygon", 1)
    gizmo = c.app.state.viser.scene.get_handle_by_name("/editor/gizmo")
    centroid = shapely.Polygon(np.array(L_SHAPE) + (-0.5, 3.0)).centroid
    assert tuple(gizmo.position[:2]) == pytest.approx((centroid.x, centroid.y), abs=1e-6)
    assert tools.move_selected(centroid.x + 0.5, centroid.y + 0.5)
    np.testing.assert_allclose(sb.scenario.obstacles.polygons[1].polygon, np.array(L_SHAPE) + (0.0, 3.5), atol=1e-3)
    np.testing.assert_allclose(sb.sim.polygons(sb.state, 0)[1], sb.scenario.polygon_vertices()[1])
    assert tools.delete_selected() and sb.scenario.num_polygons == 1
    mesh, _ = polygon_nodes(scene)
    assert mesh.vertices.shape == (8, 3)
    # A human's first click inside a polygon is refused at once.
    tools.set_tool("human")
    tools.click(-1.5, 1.5)
    assert "inside obstacles.polygons[0]" in tools.last_message and tools.pending is None


# ------------------------------------------------------------------------------ the scene
def test_office_draws_every_polygon_once_and_a_tick_sends_none(make_client):
    c = make_client("office", policy="orca")
    sb, scene = c.app.state.sandbox, c.app.state.scene
    rings = sb.sim.polygons(sb.state, 0)
    assert len(rings) == 9  # 7 fixed, then the 2 random boxes as drawn
    mesh, outline = polygon_nodes(scene)
    k = sum(len(r) for r in rings)
    assert mesh.vertices.shape == (2 * k, 3)  # each corner at the ground and at the top
    assert mesh.faces.shape == (sum(len(r) - 2 + 2 * len(r) for r in rings), 3)
    k0 = len(rings[0])
    np.testing.assert_allclose(mesh.vertices[:k0, :2], rings[0], atol=1e-6)
    np.testing.assert_allclose(mesh.vertices[k0 : 2 * k0], np.c_[rings[0], np.full(k0, OBSTACLE_HEIGHT)], atol=1e-6)
    np.testing.assert_array_equal(mesh.batched_colors, [OBSTACLE])  # as the circles' instances
    np.testing.assert_allclose(outline.points[:, 0, :2], np.concatenate(rings), atol=1e-6)
    assert np.allclose(outline.points[..., 2], OBSTACLE_HEIGHT + 0.005)
    # The polygons are drawn as the mesh, not also as wall boxes: the walls node holds the walls.
    assert scene.h["walls"].batched_positions.shape == (sb.sim.n_walls, 3)
    # Ticks send nothing for the polygons, and do not rebuild them.
    before = arrays(scene) | {("/world/polygons", "vertices"): mesh.vertices.copy()}
    c.post("/api/sim/step", json={"steps": 3})
    assert scene.h["polygons"][0] is mesh
    diff = changed(before, arrays(scene))
    assert not [key for key in diff if key[0].startswith("/world/polygon")], diff
    # A reset draws new random boxes: the mesh follows them, the fixed polygons stay.
    c.post("/api/sim/reset", json={"seed": 11})
    new = sb.sim.polygons(sb.state, 0)
    assert not np.allclose(np.concatenate(new[7:]), np.concatenate(rings[7:]))
    mesh2, outline2 = polygon_nodes(scene)
    assert mesh2 is not mesh
    np.testing.assert_allclose(outline2.points[:, 0, :2], np.concatenate(new), atol=1e-6)


def test_a_scene_without_polygons_has_no_polygon_node(make_client, small_dir):
    c = make_client("small", policy="orca")
    assert c.app.state.scene.h["polygons"] == []
    assert c.app.state.viser.scene.get_handle_by_name("/world/polygons") is None
