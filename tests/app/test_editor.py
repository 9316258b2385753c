"""The editor's pure scenario operations and the conversion of a random draw to fixed entities."""

from __future__ import annotations

import numpy as np
import pytest
from hamron_app import editor
from hamron_app.editor import EditError

from hamron.sim.scenario import load_scenario
from hamron.sim.simulator import Simulator

from .conftest import small_scenario


def test_to_fixed_reproduces_the_draw():
    sc = load_scenario("paper_default")
    st, _ = Simulator(sc, 1).reset(np.random.default_rng(4))
    fixed = editor.to_fixed(sc, st)
    assert editor.is_fixed(fixed) and not editor.is_fixed(sc)
    assert (fixed.num_obstacles, fixed.num_humans, fixed.num_robots) == (15, 15, 3)
    st2, _ = Simulator(fixed, 1).reset(np.random.default_rng(0))
    for name in ("obstacles", "human_pos", "human_goal", "robot_pos", "robot_goal"):
        np.testing.assert_allclose(getattr(st2, name), getattr(st, name), atol=1e-3)
    gen = editor.generation_of(fixed)
    assert (gen.obstacles.random.count, gen.humans.count, gen.robots.count) == (15, 15, 3)
    assert editor.generation_of(sc) is sc


def test_doorway_keeps_its_walls_and_fixed_humans():
    sc = load_scenario("doorway")
    st, _ = Simulator(sc, 1).reset(np.random.default_rng(0))
    fixed = editor.to_fixed(sc, st)
    assert len(fixed.walls) == 2 and len(fixed.humans.fixed) == 6
    assert fixed.humans.fixed[0].start == sc.humans.fixed[0].start


def test_office_keeps_its_polygons_and_fixes_its_random_boxes():
    sc = load_scenario("office")
    sim = Simulator(sc, 1)
    st, _ = sim.reset(np.random.default_rng(3))
    fixed = editor.to_fixed(sc, st)
    assert editor.is_fixed(fixed) and fixed.obstacles.random_boxes.count == 0
    assert len(fixed.obstacles.polygons) == sc.num_polygons  # the 7 fixed ones, then the 2 drawn boxes as boxes
    assert fixed.obstacles.polygons[:7] == sc.obstacles.polygons
    st2, _ = Simulator(fixed, 1).reset(np.random.default_rng(0))
    for a, b in zip(Simulator(fixed, 1).polygons(st2, 0), sim.polygons(st, 0), strict=True):
        np.testing.assert_allclose(a, b, atol=2e-3)
    gen = editor.generation_of(fixed)
    assert gen.obstacles.polygons == fixed.obstacles.polygons  # randomise keeps the furniture
    assert editor.clear(fixed).obstacles.polygons == []


def test_adds_and_refusals():
    sc = small_scenario()
    sc2 = editor.add_obstacle(sc, -2.0, 0.0, 0.5)
    assert sc2.obstacles.fixed[-1].x == -2.0 and len(sc.obstacles.fixed) == 2  # the input is untouched
    cases = [
        (lambda: editor.add_obstacle(sc, 0.3, 3.0, 0.3), "overlaps obstacles.fixed[0]"),
        (lambda: editor.add_obstacle(sc, 5.9, 0.0, 0.3), "reaches outside the arena"),
        (lambda: editor.add_obstacle(sc, 7.0, 0.0, 0.3), "outside the arena"),
        (lambda: editor.add_obstacle(sc, -4.5, -3.0, 0.3), "inside obstacles"),  # on robot 0's start
        (lambda: editor.add_obstacle(sc, 0.0, 0.0, -1.0), "radius"),
        (lambda: editor.add_robot(sc, (-4.5, -3.2), (4.0, 0.0)), "overlaps"),
        (lambda: editor.add_robot(sc, (-2.0, -5.0), (-2.1, -5.0)), "goal is on the start"),
        (lambda: editor.add_robot(sc, (-2.0, -5.0), (4.5, 3.0)), "overlaps robots.fixed[0].goal"),
        (lambda: editor.add_robot(sc, (-2.0, -5.0), (6.5, 0.0)), "outside the arena"),
        (lambda: editor.add_human(sc, (0.0, 3.2), (3.0, 3.0)), "inside obstacles.fixed[0]"),
        (lambda: editor.add_wall(sc, (-4.5, -4.0), (-4.5, -2.0)), "touches walls"),
        (lambda: editor.add_wall(sc, (1.0, 1.0), (1.0, 1.0)), "distinct"),
    ]
    for fn, words in cases:
        with pytest.raises(EditError, match="refused") as info:
            fn()
        assert words in str(info.value), (words, str(info.value))


def test_edits_need_fixed_entities_and_keep_a_robot():
    with pytest.raises(EditError, match="random"):
        editor.add_obstacle(load_scenario("paper_default"), 0, 0, 0.3)
    sc = small_scenario(robots=1)
    with pytest.raises(EditError, match="at least one robot"):
        editor.delete(sc, ("robot", 0))
    with pytest.raises(EditError, match="no entity"):
        editor.delete(sc, ("obstacle", 7))
    assert editor.delete(sc, ("human_goal", 1)).num_humans == 3  # deleting a goal deletes its human
    cleared = editor.clear(small_scenario())
    assert (len(cleared.obstacles.fixed), len(cleared.humans.fixed), len(cleared.robots.fixed)) == (0, 0, 1)


def test_move_and_pick():
    sc = small_scenario()
    assert editor.pick(sc, (0.1, 3.6)) == ("obstacle", 0)
    assert editor.pick(sc, (4.4, 3.0)) == ("robot_goal", 0)
    assert editor.pick(sc, (-4.5, -0.4)) == ("robot", 1)
    assert editor.pick(sc, (5.0, -5.0)) is None
    moved = editor.move(sc, ("obstacle", 0), (-1.0, 4.5))
    assert (moved.obstacles.fixed[0].x, moved.obstacles.fixed[0].y) == (-1.0, 4.5)
    with pytest.raises(EditError, match="overlaps"):
        editor.move(sc, ("obstacle", 0), (2.0, -3.0))
    walled = editor.add_wall(sc, (-1.0, 5.0), (1.0, 5.0))
    shifted = editor.move(walled, ("wall", 0), (0.0, 4.0))
    assert shifted.walls[0].start == (-1.0, 4.0) and shifted.walls[0].end == (1.0, 4.0)


def test_draw_tries_further_seeds_and_says_when_it_cannot():
    sc = load_scenario("paper_default")
    st = editor.draw(sc, 0)
    assert st.obstacles.shape == (1, 15, 3)
    blocked = small_scenario().model_copy(update={"robots": small_scenario().robots.model_copy(update={"count": 1})})
    blocked = blocked.model_copy(update={"sim": blocked.sim.model_copy(update={"robot": blocked.sim.robot.model_copy(update={"min_goal_distance": 50.0})})})
    with pytest.raises(EditError, match="cannot be drawn"):
        editor.draw(blocked, 0, tries=2)


def test_non_finite_coordinates_are_refused_by_name():
    # Every comparison with NaN is false, so the arena check alone let NaN through; the schema's
    # finite-number rule refuses it, in every edit.
    sc = small_scenario()
    cases = [
        (lambda: editor.add_obstacle(sc, float("nan"), 5.0, 0.5), "obstacles.fixed.2.x"),
        (lambda: editor.add_obstacle(sc, 1.0, 1.0, float("inf")), "obstacles.fixed.2.radius"),
        (lambda: editor.add_human(sc, (1e308, float("nan")), (1.0, 1.0)), "humans.fixed.4.start"),
        (lambda: editor.add_robot(sc, (-2.0, -5.0), (float("-inf"), 0.0)), "robots.fixed.3.goal.0"),
        (lambda: editor.add_wall(sc, (0.0, 0.0), (float("nan"), 1.0)), "walls.0.end.0"),
        (lambda: editor.move(sc, ("obstacle", 0), (float("nan"), 0.0)), "obstacles.fixed.0.x"),
        (lambda: editor.move(sc, ("robot_goal", 1), (0.0, float("inf"))), "robots.fixed.1.goal.1"),
    ]
    for fn, field in cases:
        with pytest.raises(EditError, match="finite number") as info:
            fn()
        assert field in str(info.value), (field, str(info.value))
