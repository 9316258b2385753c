"""LiDAR benchmark: the compiled kernel vs a plain numpy-broadcast implementation.

Scene (seeded): a 12 m arena centred at the origin with its 4 border walls, 15 obstacles
(radius 0.2-0.8 m), 15 humans and 3 robots (radius 0.3 m); every robot casts 230 rays over
230 deg, range 6 m, and ignores its own body. Prints the time of one scan (one robot casting,
the two others in the scene) and scans per second for E in {1, 16, 256} environments x 3 robots,
compile time excluded.

    python bench/lidar_bench.py [--rays 230] [--fov 230] [--range 6] [--seconds 1.0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hamron.sim.lidar import SCAN_TWINS, LidarParams, LidarRobots, LidarWorld, lidar_scan  # noqa: E402
from hamron.sim.observation import lidar_angles  # noqa: E402

HALF = 6.0  # arena half-width (m)
N_OBS, N_HUM, N_ROB = 15, 15, 3


def make_scene(E: int, rng: np.random.Generator):
    """Obstacles, humans and robots concatenated as the simulator does: [E, C, 3]."""
    C = N_OBS + N_HUM + N_ROB
    circles = np.empty((E, C, 3))  # [E, C, 3]
    circles[:, :N_OBS, :2] = rng.uniform(-HALF + 1, HALF - 1, (E, N_OBS, 2))
    circles[:, :N_OBS, 2] = rng.uniform(0.2, 0.8, (E, N_OBS))
    circles[:, N_OBS:, :2] = rng.uniform(-HALF + 0.5, HALF - 0.5, (E, N_HUM + N_ROB, 2))
    circles[:, N_OBS:, 2] = 0.3
    valid = np.ones((E, C), bool)  # [E, C]
    origin = np.ascontiguousarray(circles[:, N_OBS + N_HUM:, :2])  # [E, R, 2] robot centres
    yaw = rng.uniform(-np.pi, np.pi, (E, N_ROB))  # [E, R]
    self_circle = np.arange(N_OBS + N_HUM, C, dtype=np.int64)  # [R]
    h = HALF
    border = np.array([[-h, -h, h, -h], [h, -h, h, h], [h, h, -h, h], [-h, h, -h, -h]])
    segments = np.ascontiguousarray(np.broadcast_to(border, (E, 4, 4)))  # [E, W, 4]
    return origin, yaw, circles, valid, self_circle, segments


def kernel_args(scene, ray_angles, max_range, out):
    """lidar_scan's arguments for a make_scene scene."""
    origin, yaw, circles, valid, self_circle, segments = scene
    return (LidarRobots(origin=origin, yaw=yaw, self_circle=self_circle),
            LidarWorld(circles=circles, circle_valid=valid, segments=segments, two_sided=segments.shape[1]),
            LidarParams(ray_angles=ray_angles, max_range=float(max_range)), out)


def serial_scan(robots, world, params, out):
    """The serial twin, whatever the batch size."""
    SCAN_TWINS.serial(tuple(robots), tuple(world), tuple(params), out)


def numpy_scan(origin, yaw, circles, circle_valid, self_circle, segments, ray_angles, max_range,
               out):
    """The same scan by numpy broadcasting over [E, R, n, C] (no culling)."""
    E, R = yaw.shape
    C = circles.shape[1]
    th = yaw[..., None] + ray_angles  # [E, R, n]
    ux = np.cos(th)[..., None]  # [E, R, n, 1]
    uy = np.sin(th)[..., None]
    f = origin[:, :, None, :] - circles[:, None, :, :2]  # [E, R, C, 2]
    c = (f * f).sum(-1) - circles[:, None, :, 2] ** 2  # [E, R, C]
    use = circle_valid[:, None, :] & (np.arange(C) != self_circle[:, None])[None]  # [E, R, C]
    b = f[:, :, None, :, 0] * ux + f[:, :, None, :, 1] * uy  # [E, R, n, C]
    disc = b * b - c[:, :, None, :]  # [E, R, n, C]
    hit = use[:, :, None, :] & (disc >= 0) & (b < 0)
    t = np.where(hit, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf).min(-1)  # [E, R, n]
    s = segments[:, None, :, 2:] - segments[:, None, :, :2]  # [E, 1, W, 2]
    q = segments[:, None, :, :2] - origin[:, :, None, :]  # [E, R, W, 2]
    denom = ux * s[:, :, None, :, 1] - uy * s[:, :, None, :, 0]  # [E, R, n, W]
    qs = (q[..., 0] * s[..., 1] - q[..., 1] * s[..., 0])[:, :, None, :]  # [E, R, 1, W]
    qu = q[:, :, None, :, 0] * uy - q[:, :, None, :, 1] * ux  # [E, R, n, W]
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = qs / denom
        v = qu / denom
    ok = (denom != 0) & (ts >= 0) & (v >= 0) & (v <= 1)
    t = np.minimum(t, np.where(ok, ts, np.inf).min(-1))
    np.minimum(t, max_range, out=out)
    out[(use & (c <= 0)).any(-1)] = 0.0


def rate(fn, args, seconds):
    """Calls per second of fn(*args) over about `seconds` (after one warm-up call)."""
    fn(*args)
    n, t0 = 0, time.perf_counter()
    while True:
        fn(*args)
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=int, default=230)
    ap.add_argument("--fov", type=float, default=230.0)
    ap.add_argument("--range", type=float, default=6.0)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing per figure")
    args = ap.parse_args()
    angles = lidar_angles(args.fov, args.rays)
    rng = np.random.default_rng(0)

    import numba

    print(f"{args.rays} rays, {args.fov:g} deg, {args.range:g} m; {N_OBS} obstacles, "
          f"{N_HUM} humans, {N_ROB} robots, 4 walls; numba {numba.__version__}, "
          f"{numba.get_num_threads()} threads, OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY', '(unset)')}, load {os.getloadavg()[0]:.2f}")

    t0 = time.perf_counter()
    scene = make_scene(1, rng)
    lidar_scan(*kernel_args(scene, angles, args.range, np.empty((1, N_ROB, args.rays))))
    scene16 = make_scene(16, rng)
    lidar_scan(*kernel_args(scene16, angles, args.range, np.empty((16, N_ROB, args.rays))))
    print(f"compile (or cache load): {time.perf_counter() - t0:.2f} s")

    # check the two implementations agree on the timed scene
    s256 = make_scene(256, rng)
    a = np.empty((256, N_ROB, args.rays))
    b = np.empty_like(a)
    lidar_scan(*kernel_args(s256, angles, args.range, a))
    numpy_scan(*s256, angles, args.range, b)
    print(f"max |kernel - numpy| on 256 envs: {np.abs(a - b).max():.2e}")

    # one scan: one robot casting, the other two robots stay in the scene as circles
    origin, yaw, circles, valid, self_circle, segments = scene
    one = (origin[:, :1].copy(), yaw[:, :1].copy(), circles, valid, self_circle[:1].copy(), segments)
    print("\none scan (E=1, 1 robot):")
    r = rate(lidar_scan, kernel_args(one, angles, args.range, np.empty((1, 1, args.rays))), args.seconds)
    print(f"  numba: {1e6 / r:8.1f} us")
    r = rate(numpy_scan, one + (angles, args.range, np.empty((1, 1, args.rays))), args.seconds)
    print(f"  numpy: {1e6 / r:8.1f} us")

    print("\n   E  impl            calls/s   robot-scans/s   vs numpy")
    for E in (1, 16, 256):
        scene_e = make_scene(E, rng)
        out = np.empty((E, N_ROB, args.rays))
        r_np = rate(numpy_scan, scene_e + (angles, args.range, out), args.seconds)
        kernel = kernel_args(scene_e, angles, args.range, out)
        rows = [("numba", rate(lidar_scan, kernel, args.seconds))]
        if E > 1:  # lidar_scan runs the parallel twin from PARALLEL_MIN_ENVS up; the serial one too
            rows.append(("numba serial", rate(serial_scan, kernel, args.seconds)))
        for name, r in rows:
            print(f"{E:4d}  {name:12s} {r:10.0f}  {r * E * N_ROB:14.0f}  {r / r_np:7.1f}x")
        print(f"{E:4d}  {'numpy':12s} {r_np:10.0f}  {r_np * E * N_ROB:14.0f}")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
