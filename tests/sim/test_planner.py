"""Global waypoints (hamron/sim/planner.py): the grid, the paths, following them, and the
simulator's reward and observation with the planner on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from scipy import ndimage

from hamron.sim.env import VectorEnv
from hamron.sim.observation import S
from hamron.sim.planner import (
    BLOCKED,
    NEAR,
    blocked_grid,
    blocked_grids,
    follow_paths,
    goals_in_sight,
    path_length,
    plan_path,
)
from hamron.sim.scenario import Scenario, load_scenario
from hamron.sim.shapes import StaticMap
from hamron.sim.simulator import Simulator, border_walls
from hamron.sim.state import SUCCESS

RES = 0.1
HALF = 6.0


def planning(sc: Scenario, **planner) -> Scenario:
    """``sc`` with the planner on (and any other planner settings)."""
    cfg = sc.sim.planner.model_copy(update={"enabled": True, **planner})
    return sc.model_copy(update={"sim": sc.sim.model_copy(update={"planner": cfg})})


def world(walls=(), circles=(), polygons=()) -> StaticMap:
    w = np.concatenate([border_walls(HALF), np.asarray(walls, float).reshape(-1, 4)])
    return StaticMap.from_arrays(HALF, w, np.asarray(circles, float).reshape(-1, 3), [np.asarray(p, float) for p in polygons])


def test_the_grid_blocks_what_lies_within_the_inflation_of_a_circle_and_the_borders():
    grid = blocked_grid(world(circles=[(1.0, -0.5, 0.7)]), HALF, RES, 0.35, comfort=0.3)
    assert grid.shape == (120, 120)
    blocked, near = grid == BLOCKED, grid == NEAR
    c = -HALF + (np.arange(120) + 0.5) * RES
    x, y = np.meshgrid(c, c)
    to_circle = np.hypot(x - 1.0, y + 0.5) - 0.7
    to_border = HALF - np.maximum(abs(x), abs(y))
    d = np.minimum(to_circle, to_border)
    assert blocked[d < 0.35 - 0.01].all()  # the buffered circle is a 32-gon: 0.5% short of the radius
    assert not blocked[d > 0.35 + 1e-9].any()
    # the comfort band, measured on the grid between cell centres: within a cell of the exact one
    assert near[(d > 0.35 + 1e-9) & (d < 0.65 - RES)].all() and not near[d > 0.65 + RES].any()
    assert blocked[int((-0.5 + HALF) / RES), int((1.0 + HALF) / RES)]  # row y, column x


def merged_grid(m: StaticMap, resolution: float, inflation: float, comfort: float) -> np.ndarray:
    """The grid the slow way, as an oracle: every cell centre tested against the union of the
    grown parts, the comfort band from scipy's Euclidean distance transform."""
    parts = [shapely.buffer(m.walls, inflation, quad_segs=8), shapely.buffer(m.polygons, inflation, quad_segs=8)]
    parts.append(shapely.buffer(shapely.points(m.circles[:, :2]), m.circles[:, 2] + inflation, quad_segs=8))
    area = shapely.union_all(np.concatenate(parts))
    n = round(2 * HALF / resolution)
    c = -HALF + (np.arange(n) + 0.5) * resolution
    blocked = shapely.intersects_xy(area, *np.meshgrid(c, c))
    grid = np.where(blocked, BLOCKED, 0).astype(np.uint8)
    if comfort > 0:
        grid[~blocked & (ndimage.distance_transform_edt(~blocked) * resolution <= comfort)] = NEAR
    return grid


@pytest.mark.parametrize("name", ["paper_default", "procedural", "office"])
def test_grids_planned_in_one_batch_equal_each_map_merged_and_tested_at_every_cell(name):
    sc = planning(load_scenario(name))
    env = VectorEnv(sc, num_envs=6, seed=11)
    env.reset()
    maps = [env.sim.static_map(env.state, e) for e in range(6)]
    assert len({(m.circles.tobytes(), *shapely.to_wkb(m.polygons)) for m in maps}) == 6  # six different maps
    for resolution, inflation, comfort in ((0.1, 0.35, 0.3), (0.1, 0.35, 0.0), (0.25, 0.5, 1.3)):
        grids = blocked_grids(maps, HALF, resolution, inflation, comfort)
        for m, grid in zip(maps, grids, strict=True):
            np.testing.assert_array_equal(grid, merged_grid(m, resolution, inflation, comfort))
    # what the simulator planned on at the reset is the same batch
    cfg = sc.sim
    expect = blocked_grids(maps, HALF, cfg.planner.resolution, cfg.robot.radius + cfg.planner.clearance, cfg.planner.comfort)
    np.testing.assert_array_equal(env.state.plans.grid, expect)


def test_an_open_arena_gives_the_straight_line():
    blocked = blocked_grid(world(), HALF, RES, 0.35)
    start, goal = (-4.03, -3.71), (3.58, 4.12)
    pts = plan_path(blocked, start, goal, HALF, RES)
    assert len(pts) == 2
    np.testing.assert_allclose(pts, [start, goal])
    assert path_length(pts) == pytest.approx(math.dist(start, goal))


def test_the_path_goes_through_the_doorway_and_keeps_its_clearance():
    m = world(walls=[(0.0, -6.0, 0.0, -0.6), (0.0, 0.6, 0.0, 6.0)])
    blocked = blocked_grid(m, HALF, RES, 0.35)
    start, goal = np.array([-4.0, 4.0]), np.array([4.0, 4.0])
    pts = plan_path(blocked, start, goal, HALF, RES)
    np.testing.assert_allclose(pts[[0, -1]], [start, goal])
    line = shapely.LineString(pts)
    crossing = line.intersection(shapely.LineString([(0, -6), (0, 6)]))
    assert abs(crossing.y) < 0.6 - 0.3  # through the door, with the robot's body inside it
    samples = np.array([line.interpolate(f, normalized=True).coords[0] for f in np.linspace(0, 1, 400)])
    assert m.clearance(samples).min() > 0.3  # never touches a wall (radius 0.3)
    # the shortest way is about the two straight legs through the door's nearer edge
    legs = math.dist(start, (0, 0.6 - 0.35)) + math.dist((0, 0.6 - 0.35), goal)
    assert legs - 0.05 < path_length(pts) < legs + 0.3


def test_a_polygon_is_walked_around():
    box = [(-1.0, -2.0), (1.0, -2.0), (1.0, 2.0), (-1.0, 2.0)]
    m = world(polygons=[box])
    pts = plan_path(blocked_grid(m, HALF, RES, 0.35), (-3.0, 0.0), (3.0, 0.0), HALF, RES)
    line = shapely.LineString(pts)
    assert not line.intersects(shapely.Polygon(box).buffer(0.3))
    assert len(pts) >= 4  # it bends round two corners


def test_an_unreachable_goal_gets_the_straight_line():
    pen = [(2.0, 2.0, 4.0, 2.0), (4.0, 2.0, 4.0, 4.0), (4.0, 4.0, 2.0, 4.0), (2.0, 4.0, 2.0, 2.0)]
    pts = plan_path(blocked_grid(world(walls=pen), HALF, RES, 0.35), (-3.0, -3.0), (3.0, 3.0), HALF, RES)
    np.testing.assert_allclose(pts, [(-3.0, -3.0), (3.0, 3.0)])


def follow(path, pos, progress=0.0, lookahead=1.5):
    path = np.asarray(path, float)
    arr = np.empty((1, 1, 8, 2))
    arr[0, 0, : len(path)] = path
    arr[0, 0, len(path) :] = path[-1]
    prog = np.full((1, 1), progress)
    rem, wp, dev = np.zeros((1, 1)), np.zeros((1, 1, 2)), np.zeros((1, 1))
    follow_paths(arr, np.array([[len(path)]]), np.asarray(pos, float).reshape(1, 1, 2), np.ones((1, 1), bool), lookahead, prog, rem, wp, dev)
    return prog[0, 0], rem[0, 0], wp[0, 0], dev[0, 0]


def test_following_an_l_shaped_path():
    path = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0)]  # 7 m
    s, rem, wp, dev = follow(path, (1.0, 0.5))
    assert (s, dev) == pytest.approx((1.0, 0.5))
    assert rem == pytest.approx(6.0 + 0.5)
    np.testing.assert_allclose(wp, (2.5, 0.0))
    s, rem, wp, dev = follow(path, (3.5, 0.0), progress=3.0)  # the waypoint turns the corner
    np.testing.assert_allclose(wp, (4.0, 1.0))
    assert rem == pytest.approx(3.5)
    s, rem, wp, dev = follow(path, (4.2, 2.8), progress=6.0)  # near the end: the goal
    np.testing.assert_allclose(wp, (4.0, 3.0))
    assert rem == pytest.approx(0.2 + 0.2)


def test_the_closest_point_is_searched_near_the_last_one():
    # a U: the way back passes 0.5 m from the way out; a robot on the way out stays on it
    path = [(0.0, 0.0), (5.0, 0.0), (5.0, 0.5), (0.0, 0.5)]
    s, rem, _, _ = follow(path, (1.0, 0.2), progress=0.8)
    assert s == pytest.approx(1.0)
    assert rem == pytest.approx(10.5 - 1.0 + 0.2)


def doorway_env(num_envs=2, seed=0, **planner) -> VectorEnv:
    return VectorEnv(planning(load_scenario("doorway"), **planner), num_envs=num_envs, seed=seed)


def test_the_observed_goal_is_the_waypoint_and_its_distance_the_remaining_path():
    env = doorway_env()
    obs = env.reset()
    st, pl = env.state, env.state.plans
    for e in range(2):
        for r in range(3):
            rel = pl.waypoint[e, r] - st.robot_pos[e, r]
            c, s = math.cos(st.robot_yaw[e, r]), math.sin(st.robot_yaw[e, r])
            np.testing.assert_allclose(obs.state[e, r, [S["goal_x"], S["goal_y"]]], [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]], atol=1e-5)
            assert obs.state[e, r, S["goal_dist"]] == pytest.approx(pl.remaining[e, r], rel=1e-6)
            pts = pl.path[e, r, : pl.count[e, r]]
            assert pl.remaining[e, r] == pytest.approx(path_length(pts), abs=1e-9)  # at the start
            assert np.linalg.norm(pl.waypoint[e, r] - st.robot_pos[e, r]) <= 1.5 + 1e-9


def test_the_potential_reward_follows_the_remaining_path():
    env = doorway_env(num_envs=4, seed=3)
    env.reset()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(30):
        before = env.state.plans.remaining.copy()
        path = env.state.plans.path.copy()
        active = env.state.robot_active.copy()
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (4, 3, 2)))
        after = env.state.plans.remaining
        same_path = (env.state.plans.path == path).all((-1, -2))  # not respawned, reset or replanned
        steady = active & same_path
        np.testing.assert_allclose(info["reward/potential"][steady], (before - after)[steady], atol=1e-9)
        checked += steady.sum()
    assert checked > 100


def test_a_robot_pushed_off_its_path_gets_a_new_one():
    sc = planning(load_scenario("doorway"), replan_distance=1.0)
    sim = Simulator(sc, 1)
    rng = np.random.default_rng(0)
    st, _ = sim.reset(rng)
    st.robot_pos[0, 0] = st.plans.waypoint[0, 0] + np.array([0.0, 0.0])  # still on it: keeps its path
    old = st.plans.path[0, 0].copy()
    # move the robot 2 m away from its path, then step: its new path starts where it stands
    far = np.array([-4.5, -4.5]) if st.robot_pos[0, 0, 0] > 0 else np.array([4.5, -4.5])
    st.robot_pos[0, 0] = far
    st2, _ = sim.step(st, np.zeros((1, 3, 2)), rng)
    assert not np.array_equal(st2.plans.path[0, 0], old)
    np.testing.assert_allclose(st2.plans.path[0, 0, 0], st2.robot_pos[0, 0], atol=1e-9)


def test_paths_travel_with_the_state_and_come_back_when_missing():
    env = doorway_env()
    env.reset()
    env.step(np.zeros((2, 3, 2)))
    saved = env.state_dict()
    other = doorway_env(seed=5)
    other.load_state_dict(saved)
    np.testing.assert_array_equal(other.state.plans.path, env.state.plans.path)
    np.testing.assert_array_equal(other.state.plans.grid, env.state.plans.grid)
    del saved["plans"]
    other.load_state_dict(saved)  # a state saved without the planner: paths from where the robots stand
    np.testing.assert_allclose(other.state.plans.path[:, :, 0], env.state.robot_pos, atol=1e-9)


def test_without_the_planner_there_are_no_paths():
    env = VectorEnv(load_scenario("paper_default"), num_envs=2, seed=0)
    env.reset()
    assert env.state.plans is None and "plans" not in env.state_dict()


def test_driving_at_the_waypoint_goes_through_the_door():
    """A robot that only steers at its waypoint reaches a goal behind the wall, through the door,
    and earns about a step's length of potential each step on the way (a short lookahead: one
    far ahead cuts the corner before the door, as any pure pursuit does)."""
    sc = planning(load_scenario("doorway"), lookahead=0.5)
    d = sc.model_dump()
    d["humans"] = {"mode": "static", "count": 0, "fixed": []}
    d["obstacles"] = {"random": {"count": 0}}
    d["robots"] = {"count": 0, "fixed": [{"start": [-4.0, 4.0], "goal": [4.0, 4.0]}]}
    d["sim"]["end_mode"] = "remove"
    sim = Simulator(Scenario.model_validate(d), 1)
    rng = np.random.default_rng(0)
    st, obs = sim.reset(rng)
    gains = []
    for _ in range(60):
        goal = obs.state[0, 0, [S["goal_x"], S["goal_y"]]].astype(float)
        act = goal / max(np.linalg.norm(goal), 1e-9)  # full speed at the waypoint (robot frame)
        st, out = sim.step(st, act.reshape(1, 1, 2), rng)
        obs = out.obs
        if out.outcome[0, 0]:
            break
        gains.append(out.terms["reward/potential"][0, 0])
    assert out.outcome[0, 0] == SUCCESS
    assert np.median(gains) == pytest.approx(0.25, abs=0.01)  # 1 m/s for 0.25 s, along the path
    assert sum(gains) > path_length(np.array([(-4.0, 4.0), (0.0, 0.25), (4.0, 4.0)])) - 1.0


def sight(walls, pos, goal, radius=0.3, waypoint=(9.0, 9.0)):
    """``goals_in_sight`` for one robot among ``walls`` [k, 4]; returns its waypoint after."""
    wp = np.array(waypoint, float).reshape(1, 1, 2)
    segs = np.asarray(walls, float).reshape(1, -1, 4)
    goals_in_sight(segs, np.array(pos, float).reshape(1, 1, 2), np.array(goal, float).reshape(1, 1, 2),
                   np.ones((1, 1), bool), np.full((1, 1), radius), wp)  # fmt: skip
    return tuple(wp[0, 0])


def test_a_goal_is_in_sight_unless_a_wall_or_polygon_edge_comes_within_the_robot_radius():
    pos, goal = (-3.0, 0.0), (3.0, 0.0)
    assert sight([(0.0, -1.0, 0.0, 1.0)], pos, goal) == (9.0, 9.0)  # a wall across the way
    assert sight([(0.0, 0.25, 0.0, 2.0)], pos, goal) == (9.0, 9.0)  # its end within the radius
    assert sight([(0.0, 0.35, 0.0, 2.0)], pos, goal) == goal  # its end just beyond it
    assert sight([(-5.0, 1.0, 5.0, 1.0)], pos, goal) == goal  # a wall alongside
    assert sight([(0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0)], pos, goal) == goal  # spare rows are no walls
    assert sight([(0.0, 1.0, 0.0, 0.5)], pos, goal, radius=0.6) == (9.0, 9.0)  # a wider robot


def test_with_the_goal_in_sight_the_open_arena_observes_the_goal_and_the_doorway_the_path():
    # paper_default has no walls but its borders: every robot observes its goal, and sees
    # exactly what it sees without the planner (only the reward follows the path)
    sighted = VectorEnv(planning(load_scenario("paper_default"), goal_in_sight=True), num_envs=4, seed=2)
    plain = VectorEnv(load_scenario("paper_default"), num_envs=4, seed=2)
    a, b = sighted.reset(), plain.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 4, 3, 2))
    for act in actions:
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.nodes, b.nodes)
        st = sighted.state
        np.testing.assert_array_equal(st.plans.waypoint[st.robot_active], st.robot_goal[st.robot_active])
        a, b = sighted.step(act)[0], plain.step(act)[0]
    without = VectorEnv(planning(load_scenario("paper_default")), num_envs=4, seed=2).reset()
    assert not np.array_equal(without.state, plain.reset().state)  # (the waypoint, not the goal)

    door = load_scenario("doorway")
    env = VectorEnv(planning(door, goal_in_sight=True), num_envs=8, seed=0)
    env.reset()
    st = env.state
    behind = np.zeros(st.robot_active.shape, bool)
    for e in range(8):
        for k in range(3):
            line = shapely.LineString([st.robot_pos[e, k], st.robot_goal[e, k]])
            behind[e, k] = shapely.distance(line, env.sim.static_map(st, e).walls[4:]).min() < st.robot_radius[e, k]
    assert behind.any() and (~behind).any()
    at_goal = np.all(st.plans.waypoint == st.robot_goal, -1)
    np.testing.assert_array_equal(at_goal[behind], False)
    assert at_goal[~behind].all()
