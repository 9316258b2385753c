"""Procedural layouts (hamron/sim/layouts.py, Scenario.layout): what each kind draws, that its
rooms connect, that spare rows are invisible to the kernels, and that nothing spawns in a wall."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import ndimage

from hamron.sim.env import VectorEnv
from hamron.sim.layouts import KINDS, UNUSED, draw_layout, rows_needed
from hamron.sim.lidar import LidarParams, LidarRobots, LidarWorld, lidar_scan
from hamron.sim.planner import BLOCKED, blocked_grid
from hamron.sim.scenario import Scenario, load_scenario
from hamron.sim.shapes import StaticMap, segment_distances
from hamron.sim.simulator import Simulator, border_walls

HALF = 6.0
DRAW = dict(door_width=(1.0, 1.6), corridor_width=(2.0, 3.5), segment_count=(3, 6), segment_length=(1.5, 4.0))


def procedural(kinds, **kw) -> Scenario:
    d = {"name": "p", "layout": {"kinds": kinds, **kw}, "obstacles": {"random": {"count": 4}},
         "humans": {"mode": "circle_crossing", "count": 6}, "robots": {"count": 3}}  # fmt: skip
    return Scenario.model_validate(d)


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_fits_its_rows_and_the_arena(kind):
    for seed in range(100):
        walls = draw_layout(np.random.default_rng(seed), kind, HALF, **DRAW)
        assert 1 <= len(walls) <= rows_needed(kind, 6)
        assert (np.abs(walls) <= HALF + 1e-9).all()
        assert (np.linalg.norm(walls[:, 2:] - walls[:, :2], axis=1) > 0).all()
        if kind != "segments":  # axis-aligned
            assert ((walls[:, 0] == walls[:, 2]) | (walls[:, 1] == walls[:, 3])).all()


@pytest.mark.parametrize("kind", ["corridor", "doorway", "rooms"])
def test_the_free_space_is_one_piece_for_a_robot(kind):
    """Every door is at least 1 m wide and 0.5 m from the arm's ends: a robot (radius 0.3,
    planned with 0.05 m to spare) can reach every part of the arena."""
    for seed in range(40):
        walls = draw_layout(np.random.default_rng(seed), kind, HALF, **DRAW)
        m = StaticMap.from_arrays(HALF, np.concatenate([border_walls(HALF), walls]), np.zeros((0, 3)), [])
        free = blocked_grid(m, HALF, 0.1, 0.35) != BLOCKED
        _, pieces = ndimage.label(free)
        assert pieces == 1, (kind, seed)


def test_doors_are_as_wide_as_asked():
    for seed in range(50):
        walls = draw_layout(np.random.default_rng(seed), "doorway", HALF, **{**DRAW, "door_width": (1.2, 1.3)})
        along = 0 if walls[0, 1] == walls[0, 3] else 1  # the wall runs along x (0) or y (1)
        ends = np.sort(walls[:, [along, along + 2]], axis=1)
        ends = ends[np.argsort(ends[:, 0])]
        gaps = ends[1:, 0] - ends[:-1, 1]
        assert 1 <= len(gaps) <= 2 and ((gaps >= 1.2 - 1e-9) & (gaps <= 1.3 + 1e-9)).all()
        assert ends[0, 0] == -HALF and ends[-1, 1] == HALF  # border to border


def test_every_reset_draws_a_new_layout_and_nothing_spawns_in_a_wall():
    sc = procedural({"corridor": 1, "doorway": 1, "rooms": 1, "segments": 1})
    env = VectorEnv(sc, num_envs=16, seed=0)
    seen = set()
    for k in range(4):
        env.reset(seed=k)
        st, sim = env.state, env.sim
        for e in range(16):
            walls = st.walls[e, sim.layout_rows]
            used = walls[walls[:, 0] != UNUSED]
            seen.add(used.round(6).tobytes())
            assert (walls[walls[:, 0] == UNUSED] == UNUSED).all()
            for pts, radius in ((st.robot_pos[e], 0.3), (st.robot_goal[e], 0.3), (st.human_pos[e], 0.3)):
                assert segment_distances_min(pts, used) >= radius
            for o in st.obstacles[e]:
                assert segment_distances_min(o[None, :2], used) >= o[2]
    assert len(seen) == 64  # 16 environments x 4 resets, all different


def segment_distances_min(points, segments) -> float:
    return float(np.min([segment_distances(p, segments).min() for p in points])) if len(segments) else np.inf


def test_spare_rows_are_invisible_to_the_lidar():
    sim = Simulator(procedural({"corridor": 1, "segments": 1}, segment_count=[6, 6]), 1)
    for seed in range(20):  # a reset that draws a corridor: 2 of the 6 rows used
        st, obs = sim.reset(np.random.default_rng(seed))
        walls = st.walls[0]
        keep = ~(walls == UNUSED).all(1)
        if (~keep).sum() == 4:
            break
    assert (~keep).sum() == 4
    circles = np.concatenate([st.obstacles, np.concatenate([st.human_pos, st.human_radius[..., None]], -1),
                              np.concatenate([st.robot_pos, st.robot_radius[..., None]], -1)], 1)  # fmt: skip
    robots = LidarRobots(origin=st.robot_pos.copy(), yaw=st.robot_yaw.copy(), self_circle=sim.robot_self_circle)
    params = LidarParams(ray_angles=sim.ray_angles, max_range=6.0)
    outs = []
    for segs, two_sided in ((walls[None], sim.n_walls), (walls[keep][None], int(keep[: sim.n_walls].sum()))):
        out = np.empty((1, sim.R, len(sim.ray_angles)))
        world = LidarWorld(circles=circles, circle_valid=np.ones(circles.shape[:2], bool), segments=np.ascontiguousarray(segs), two_sided=two_sided)
        lidar_scan(robots, world, params, out)
        outs.append(out)
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_allclose(outs[0][0], obs.lidar[0], atol=1e-5)


def test_the_planner_plans_around_the_drawn_walls():
    sc = procedural({"rooms": 1})
    sc = sc.with_planner(sc.sim.planner.model_copy(update={"enabled": True}))
    env = VectorEnv(sc, num_envs=4, seed=1)
    env.reset()
    st = env.state
    for e in range(4):
        walls = st.walls[e, env.sim.layout_rows]
        for r in range(3):
            path = st.plans.path[e, r, : st.plans.count[e, r]]
            samples = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:], strict=True)])
            assert segment_distances_min(samples[5:-5], walls) > 0.3  # the robot's body clears every wall


def test_layout_settings_are_checked():
    with pytest.raises(ValidationError, match="kinds"):
        procedural({"hallway": 1})
    with pytest.raises(ValidationError, match="at least one weight"):
        procedural({"corridor": 0})
    with pytest.raises(ValidationError, match="door_width"):
        procedural({"doorway": 1}, door_width=[1.5, 1.0])
    d = procedural({"doorway": 1}).model_dump()
    d["robots"] = {"count": 0, "fixed": [{"start": [-4, -4], "goal": [4, 4]}]}
    with pytest.raises(ValidationError, match="layout: procedural walls cannot be combined with fixed"):
        Scenario.model_validate(d)


def test_the_shipped_procedural_scenario_plans_and_paper_default_has_no_layout():
    sc = load_scenario("procedural")
    assert sc.layout is not None and sc.sim.planner.enabled
    assert load_scenario("paper_default").layout is None
    assert Simulator(load_scenario("paper_default"), 1).layout_rows == slice(4, 4)
