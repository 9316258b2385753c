"""Simulator throughput: robot-steps per second on paper_default with 3 robots (policy excluded).

Prints, for E in {1, 16, 256} environments, environment steps/s and robot-steps/s with random
actions (auto-resets and respawns included), the time of one LiDAR scan and of one social-force
update. Compilation is done before timing. Run: ``python bench/sim_bench.py [--seconds S]``;
``docs/performance.md`` keeps the readings.
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from hamron.sim.env import VectorEnv
from hamron.sim.lidar import LidarParams, LidarRobots, LidarWorld, lidar_scan
from hamron.sim.scenario import load_scenario
from hamron.sim.social_force import Crowd, Surroundings, social_force_velocity


def bench_env(num_envs: int, seconds: float, robots: int) -> tuple[float, float]:
    sc = load_scenario("paper_default").with_robots(robots)
    env = VectorEnv(sc, num_envs=num_envs, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(64, num_envs, robots, 2))
    for k in range(5):  # warm-up (compilation)
        env.step(actions[k])
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(actions[steps % 64])
        steps += 1
    dt = time.perf_counter() - t0
    return steps * num_envs / dt, steps * num_envs * robots / dt


def bench_scan(repeats: int = 2000) -> float:
    sc = load_scenario("paper_default")
    env = VectorEnv(sc, num_envs=1, seed=0)
    env.reset()
    st, sim = env.state, env.sim
    circles = np.concatenate(
        [st.obstacles, np.concatenate([st.human_pos, st.human_radius[..., None]], -1),
         np.concatenate([st.robot_pos, st.robot_radius[..., None]], -1)], 1,
    )  # fmt: skip
    robots = LidarRobots(origin=st.robot_pos[:, :1].copy(), yaw=st.robot_yaw[:, :1].copy(),
                         self_circle=sim.robot_self_circle[:1])
    world = LidarWorld(circles=circles, circle_valid=np.ones(circles.shape[:2], bool), segments=st.walls)
    params = LidarParams(ray_angles=sim.ray_angles, max_range=float(sc.sim.lidar.max_range))
    args = (robots, world, params, np.empty((1, 1, len(sim.ray_angles))))
    lidar_scan(*args)
    t0 = time.perf_counter()
    for _ in range(repeats):
        lidar_scan(*args)
    return (time.perf_counter() - t0) / repeats


def bench_social_force(num_envs: int, repeats: int) -> float:
    """Seconds per social_force_velocity call on paper_default's first state (15 humans, 15
    obstacles, 4 walls per environment), call included."""
    env = VectorEnv(load_scenario("paper_default"), num_envs=num_envs, seed=0)
    env.reset()
    st, sim = env.state, env.sim
    crowd = Crowd(pos=st.human_pos, vel=st.human_vel, goal=st.human_goal, pref_speed=st.human_speed,
                  active=np.ones(st.human_speed.shape, bool))
    surroundings = Surroundings(obstacles=st.obstacles, segments=st.walls)
    out = np.empty_like(st.human_vel)
    social_force_velocity(crowd, surroundings, sim.sf_params, sim.cfg.dt, out)
    t0 = time.perf_counter()
    for _ in range(repeats):
        social_force_velocity(crowd, surroundings, sim.sf_params, sim.cfg.dt, out)
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--robots", type=int, default=3)
    args = p.parse_args()
    wait = os.environ.get("OMP_WAIT_POLICY", "unset (numba's default: spin)")
    print(
        f"paper_default, {args.robots} robots, 15 humans, 15 obstacles, 230-ray LiDAR; load {os.getloadavg()[0]:.2f},"
        f" {os.cpu_count()} cpus, {numba.get_num_threads()} numba threads, OMP_WAIT_POLICY {wait}"
    )
    print(f"one LiDAR scan (1 robot, 230 rays, call included): {bench_scan() * 1e6:.1f} us")
    print(f"{'E':>5} {'env-steps/s':>12} {'robot-steps/s':>14}")
    for e in (1, 16, 256):
        env_sps, robot_sps = bench_env(e, args.seconds, args.robots)
        print(f"{e:>5} {env_sps:>12,.0f} {robot_sps:>14,.0f}")
    # last, so that the throughput rows run as they always have (its E = 256 call starts numba's
    # thread pool)
    sf1, sf256 = bench_social_force(1, 4000), bench_social_force(256, 100)
    print(f"one social-force update (15 humans, call included): E=1 {sf1 * 1e6:.1f} us;"
          f" E=256 {sf256 / 256 * 1e6:.2f} us per environment")
    print("targets: >= 200,000 robot-steps/s at E=256; >= 5,000 env-steps/s at E=1")


if __name__ == "__main__":
    main()
