"""Sandbox throughput: ticks per second of simulate + policy + draw, what the browser gets of it,
and click-to-scene latency.

A scene of 10 robots, 30 circle-crossing humans and 15 obstacles (radii 0.2-0.6 m, so that the
12 m arena can still be drawn at random), every overlay on and for every robot (LiDAR rays,
FoV1 wedges, FoV2 circles, predicted trajectories, attention edges, trails, goals, labels), with
a client connected: a real headless chromium (``--client browser``, the default when
``/usr/bin/chromium`` exists) or none. The tick loop runs unthrottled (as fast as it can) and
loops episodes; each tick is one ``Sandbox.tick()``: policy act + simulator step + scene and GUI
update. Targets: >= 20 ticks/s, click to scene < 100 ms.

Policies: ORCA, and HAMRON (the shipped checkpoint if there is one, else an untrained network of
the default size: the same compute). Prints the figures and the machine's load.

The browser at real time (first, with a browser client): HAMRON playing paced at real time (the
tick thread's ``dt / speed`` at speed 1), every overlay of the selected robot on (the default
"selected robot only"; when it finishes, the bench follows the first robot still running). Two
lines: ``browser frames/s: N`` (requestAnimationFrame callbacks the page ran per second: the
viewer renders on demand, and each tick asks for frames, so this is how fast it draws) and
``bytes/tick: N`` (websocket payload bytes the page received, counted by Playwright on the
browser's side, over the ticks served meanwhile); ``--breakdown`` adds what those bytes were.

Run: ``python bench/sandbox_bench.py [--seconds 10] [--realtime-seconds 15] [--client browser|none]
[--breakdown] [--realtime-only] [--fixed-dpr 1]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from hamron_app.catalog import Catalog  # noqa: E402
from hamron_app.sandbox import sandbox_scenario  # noqa: E402
from hamron_app.shots import CHROMIUM  # noqa: E402
from hamron_app.shots import CHROMIUM_ARGS as ARGS  # noqa: E402

from hamron.ports import free_port  # noqa: E402
from hamron.sim.scenario import Scenario  # noqa: E402


def bench_scenario() -> Scenario:
    return Scenario.model_validate(
        {
            "name": "bench_10r_30h_15o",
            "obstacles": {"random": {"count": 15, "radius_min": 0.2, "radius_max": 0.6}},
            "humans": {"mode": "circle_crossing", "count": 30},
            "robots": {"count": 10},
        }
    )


class Timed:
    """Wraps a sandbox listener and records how long each call takes."""

    def __init__(self, fn):
        self.fn, self.times = fn, []

    def __call__(self, snap):
        t = time.perf_counter()
        self.fn(snap)
        self.times.append(time.perf_counter() - t)


def untrained_catalog(sc: Scenario) -> Catalog:
    """A catalog over a temporary workspace whose one checkpoint is an untrained HAMRON network of
    the default size (the compute of a trained one)."""
    from hamron.policy.checkpoint import save_checkpoint
    from hamron.policy.hamron_net import HamronNet, HamronNetConfig

    cfg = HamronNetConfig.from_sim(sandbox_scenario(sc).sim)
    folder = Path(tempfile.mkdtemp())
    save_checkpoint(folder / "checkpoints" / "hamron_untrained" / "policy.pt", {
        "net_config": cfg.model_dump(mode="json"), "scenario": sc.model_dump(mode="json"),
        "train_config": {}, "model": HamronNet(cfg).state_dict(),
    })  # fmt: skip
    return Catalog(folder)


def browser_at_real_time(sb, scene, page, received: list[bytes], policy: str, seconds: float, warmup: float = 8.0):
    """Play ``policy`` paced at real time with every overlay of the selected robot on; returns
    (browser frames/s, the websocket messages received meanwhile, ticks served)."""
    scene.set_overlays(lidar=True, lidar_hits=False, fov1=True, fov2=True, predictions=True, attention=True,
                       trails=True, goals=True, labels=True, all_robots=False)  # fmt: skip
    sb.set_policy(None, policy)
    sb.set_loop(True)
    sb.play()
    page.evaluate("() => { window.__frames = 0; const f = () => { window.__frames++; requestAnimationFrame(f); }; requestAnimationFrame(f); }")
    period = sb.tick_interval()

    def play(duration: float) -> int:
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < duration:
            running = np.flatnonzero(sb.snapshot().robot_active)
            if len(running) and sb.selected not in running:  # follow a robot still in the world
                sb.select(int(running[0]))
            sb.tick()
            n += 1
            time.sleep(max(0.0, t0 + n * period - time.perf_counter()))
        return n

    # Warm-up: the overlays' nodes are made and sent, and viser's adaptive resolution settles
    # (it lowers the canvas to 0.75 of the page's pixels after a few seconds of consecutive
    # frames below ~38 frames/s; frames more than 0.5 s apart never count as slow).
    play(warmup)
    # Playwright hands over the page's events only while one of its calls runs (not during
    # time.sleep): wait through it, so that what arrived before the timed run is cleared.
    page.wait_for_timeout(1000)
    page.evaluate("() => { window.__frames = 0; }")
    received.clear()
    t0 = time.perf_counter()
    ticks = play(seconds)
    fps = page.evaluate("() => window.__frames") / (time.perf_counter() - t0)
    page.wait_for_timeout(500)  # the last tick's message on its way
    sb.pause()
    return fps, list(received), ticks


def print_breakdown(messages: list[bytes], ticks: int, top: int = 25) -> None:
    """Bytes per tick of each kind of message, read from viser's wire format (16-byte header,
    zstd-compressed msgpack, then the arrays' raw buffers; viser 1.1)."""
    import collections

    import msgspec
    import zstandard

    dz = zstandard.ZstdDecompressor()
    size, count = collections.Counter(), collections.Counter()
    framing = 0
    for m in messages:
        n_inner, n_zip = int.from_bytes(m[:8], "little"), int.from_bytes(m[8:16], "little")
        inner = msgspec.msgpack.decode(dz.decompress(m[16 : 16 + n_zip], max_output_size=n_inner))
        buffers = inner["binaryBufferLengths"]
        framing += 16 + n_zip + (len(m) - 16 - n_zip - sum(buffers))  # headers, msgpack, padding
        for msg in inner["messages"]:
            props = msg.get("updates") if isinstance(msg.get("updates"), dict) else msg.get("props", {})
            key = f"{msg['type']} {msg.get('name', '')} {','.join(sorted(props)) if isinstance(props, dict) else ''}"
            size[key] += sum(_buffer_bytes(msg, buffers))
            count[key] += 1
    print(f"  {framing / ticks:8.0f} B/tick  msgpack (zstd), headers, padding")
    for key, b in size.most_common(top):
        print(f"  {b / ticks:8.0f} B/tick  {count[key] / ticks:5.2f} msg/tick  {key}")


def _buffer_bytes(obj, buffers: list[int]):
    """Sizes of the raw buffers a decoded message refers to (viser's binary placeholders)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "__binary_index" and isinstance(v, int):
                yield buffers[v]
            else:
                yield from _buffer_bytes(v, buffers)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _buffer_bytes(v, buffers)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="timed seconds per policy")
    ap.add_argument("--client", choices=("browser", "none"), default="browser" if CHROMIUM.exists() else "none")
    ap.add_argument("--clicks", type=int, default=20, help="clicks timed for the latency")
    ap.add_argument("--realtime-seconds", type=float, default=15.0, help="timed seconds of the browser at real time")
    ap.add_argument("--breakdown", action="store_true", help="print the bytes per tick of each kind of message")
    ap.add_argument("--realtime-only", action="store_true", help="only the browser at real time (skip the throughput and clicks)")
    ap.add_argument("--fixed-dpr", type=float, default=None, help="pin the viewer's resolution (viser's ?fixedDpr=; default: adaptive)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    import viser
    from hamron_app.gui import SandboxGui
    from hamron_app.sandbox import Sandbox
    from hamron_app.scene import Overlays, SceneView

    print(f"sandbox bench: 10 robots, 30 humans, 15 obstacles, every overlay for every robot; client: {args.client}")
    print(f"before: {load()}")
    cat = Catalog(tempfile.mkdtemp())  # an empty workspace: the shipped checkpoints only
    best = cat.best_checkpoint()
    if best is None:  # no checkpoint yet: an untrained network of the default size (same compute)
        cat, best = untrained_catalog(bench_scenario()), "hamron_untrained"
    sb = Sandbox(bench_scenario(), catalog=cat, policy="orca", seed=0)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    ov = Overlays(lidar=True, fov1=True, fov2=True, predictions=True, attention=True, trails=True, goals=True, labels=True, all_robots=True)
    scene = SceneView(server, ov)
    gui = SandboxGui(server, sb, scene)
    draw, panel = Timed(scene.update), Timed(gui.refresh)
    sb.add_listener(draw)
    sb.add_listener(panel)

    pw = ctx = page = None
    if args.client == "browser":
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        ctx = pw.chromium.launch_persistent_context(
            tempfile.mkdtemp(), executable_path=str(CHROMIUM), headless=True, args=ARGS, viewport={"width": 1280, "height": 800}
        )
        page = ctx.new_page()
        received: list[bytes] = []  # every websocket message the page got, payload only
        page.on("websocket", lambda ws: ws.on("framereceived", lambda m: received.append(m if isinstance(m, bytes) else m.encode())))
        query = "" if args.fixed_dpr is None else f"?fixedDpr={args.fixed_dpr}"
        page.goto(f"http://127.0.0.1:{server.get_port()}/{query}")
        page.wait_for_selector("svg.tabler-icon-cloud-check", timeout=90_000)
        t0 = time.monotonic()
        while not server.get_clients() and time.monotonic() - t0 < 30:
            time.sleep(0.1)
        time.sleep(2.0)
        print(f"browser connected ({len(server.get_clients())} client)")
        fps, per_tick, ticks = browser_at_real_time(sb, scene, page, received, best, args.realtime_seconds)
        print(f"\nbrowser at real time ({1 / sb.tick_interval():.0f} ticks/s), hamron ({best}), every overlay of the selected robot: "
              f"{ticks} ticks, {load()}")  # fmt: skip
        w, h, cw = page.evaluate("() => { const c = [...document.querySelectorAll('canvas')].sort((a, b) => b.width * b.height - a.width * a.height)[0]; return [c.width, c.height, c.clientWidth]; }")
        print(f"viewer canvas: {w} x {h} pixels ({w / cw:.2f} of its CSS size: viser's adaptive resolution)")
        print(f"browser frames/s: {fps:.1f}")
        print(f"bytes/tick: {sum(map(len, per_tick)) / ticks:.0f}")
        if args.breakdown:
            print_breakdown(per_tick, ticks)
        if args.realtime_only:
            ctx.close()
            pw.stop()
            server.stop()
            print(f"after: {load()}")
            return 0
        scene.set_overlays(all_robots=True)
        received.clear()

    rows, paced = [], []
    for label, spec in (("orca", "orca"), (f"hamron ({best})", best)):
        sb.set_policy(None, spec)
        if page is not None:  # count the browser's rendered frames over the timed run
            page.evaluate("() => { window.__frames = 0; const f = () => { window.__frames++; requestAnimationFrame(f); }; requestAnimationFrame(f); }")
        sb.set_loop(True)
        sb.play()
        for _ in range(10):  # warm-up
            sb.tick()
        draw.times.clear()
        panel.times.clear()
        ticks, tick_times = 0, []
        t_start = time.perf_counter()
        while time.perf_counter() - t_start < args.seconds:
            t = time.perf_counter()
            sb.tick()
            tick_times.append(time.perf_counter() - t)
            ticks += 1
        wall = time.perf_counter() - t_start
        fps = page.evaluate("() => window.__frames") / wall if page is not None else float("nan")
        d_ms = 1e3 * statistics.mean(draw.times)
        g_ms = 1e3 * statistics.mean(panel.times)
        tick_ms = 1e3 * statistics.mean(tick_times)
        rows.append((label, ticks / wall, tick_ms, tick_ms - d_ms - g_ms, d_ms, g_ms, 1e3 * float(np.percentile(tick_times, 95)), fps))
        if page is not None:
            # The same at a steady 20 ticks/s (the tick thread's pacing): does the browser keep up?
            page.evaluate("() => { window.__frames = 0; }")
            period, n, t_start = 1.0 / 20.0, 0, time.perf_counter()
            while time.perf_counter() - t_start < args.seconds:
                sb.tick()
                n += 1
                time.sleep(max(0.0, t_start + n * period - time.perf_counter()))
            wall = time.perf_counter() - t_start
            paced.append((label, n / wall, page.evaluate("() => window.__frames") / wall))
    sb.pause()

    print(f"\n{'policy':<34} {'ticks/s':>8} {'tick ms':>8} {'sim+pol':>8} {'scene':>7} {'gui':>6} {'p95 ms':>7} {'browser fps':>11}")
    for r in rows:
        print(f"{r[0]:<34} {r[1]:8.1f} {r[2]:8.2f} {r[3]:8.2f} {r[4]:7.2f} {r[5]:6.2f} {r[6]:7.2f} {r[7]:11.1f}")
    print("(ms per tick: all, policy + simulator, scene update, GUI update; browser fps: frames it rendered meanwhile)")
    print("target: >= 20 ticks/s of simulate + policy + draw")
    for label, rate, fps in paced:
        print(f"paced at 20 ticks/s, {label}: {rate:.1f} ticks/s served, the browser rendered {fps:.1f} frames/s")

    # Click to scene: the editor's handler, from the click to the obstacle node holding the new
    # obstacle (synchronous: the handler validates, swaps the scenario, resets and redraws).
    from hamron_app.gui import EditorTools

    tools: EditorTools = gui.tools
    tools.set_tool("obstacle")
    tools.set_radius(0.15)
    lat = []
    rng = np.random.default_rng(0)

    class Ray:
        client = None

        def __init__(self, x, y):
            self.ray_origin, self.ray_direction = (x, y, 20.0), (0.0, 0.0, -1.0)

    placed = 0
    for _ in range(args.clicks * 10):
        if placed >= args.clicks:
            break
        x, y = rng.uniform(-5.5, 5.5, 2)
        n0 = len(scene.h["obstacles"].batched_positions)
        t = time.perf_counter()
        tools.on_click(Ray(x, y))
        pos = scene.h["obstacles"].batched_positions
        if len(pos) > n0 and np.allclose(pos[-1, :2], (x, y), atol=1e-3):
            lat.append(time.perf_counter() - t)
            placed += 1
    print(f"\nclick (editor handler) -> scene holds the new obstacle: median {1e3 * statistics.median(lat):.1f} ms, "
          f"max {1e3 * max(lat):.1f} ms over {len(lat)} clicks (target < 100 ms)")  # fmt: skip

    if page is not None:
        # The same through the browser: a real click on the canvas, until the scene holds it.
        import viser.transforms as tf

        # The browser's side with the default overlays (selected robot only, no FoV2 circle).
        scene.set_overlays(all_robots=False, fov2=False)
        time.sleep(5.0)  # let the browser work through what the unthrottled run sent it
        page.evaluate("() => { window.__frames = 0; }")
        t0 = time.perf_counter()
        time.sleep(4.0)
        print(f"browser, paused, default overlays (selected robot only): {page.evaluate('() => window.__frames') / (time.perf_counter() - t0):.1f} frames/s")
        client = next(iter(server.get_clients().values()))
        cam = client.camera
        box = page.locator("canvas").nth(1).bounding_box()
        blat = []
        for _ in range(min(args.clicks, 10)):
            for _try in range(50):
                x, y = rng.uniform(-4.5, 4.5), rng.uniform(-4.5, -0.5)
                sc = sb.editable_scenario()
                if all(np.hypot(x - o.x, y - o.y) > o.radius + 0.5 for o in sc.obstacles.fixed):
                    break
            R = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
            pc = R.T @ (np.array([x, y, 0.0]) - np.asarray(cam.position))
            f = (cam.image_height / 2) / np.tan(cam.fov / 2)
            u = box["x"] + (cam.image_width / 2 + f * pc[0] / pc[2]) * box["width"] / cam.image_width
            v = box["y"] + (cam.image_height / 2 + f * pc[1] / pc[2]) * box["height"] / cam.image_height
            with scene.lock:
                n0 = len(scene.h["obstacles"].batched_positions)
            # Clicks 2 s apart: under software WebGL the page is busy for ~0.5 s after a pointer
            # move (hover picking), so back-to-back clicks queue behind it.
            time.sleep(2.0)
            t = time.perf_counter()
            page.mouse.click(u, v)
            while time.perf_counter() - t < 5.0:
                with scene.lock:
                    grown = len(scene.h["obstacles"].batched_positions) > n0
                if grown:
                    blat.append(time.perf_counter() - t)
                    break
                time.sleep(0.001)
        if blat:
            print(f"click in the browser (paused, default overlays, clicks 2 s apart) -> scene holds the new obstacle: median {1e3 * statistics.median(blat):.1f} ms, "
                  f"max {1e3 * max(blat):.1f} ms over {len(blat)} clicks")  # fmt: skip
        ctx.close()
        pw.stop()
    server.stop()
    print(f"after: {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
