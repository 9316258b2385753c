"""Soak test of the sandbox: the real app playing a crowded scene for minutes under many clients.

The server is the real app (``hamron_app.server.create_app`` under a ``uvicorn.Server``) in a
child process of its own, so that the clients' work does not share its interpreter lock; it
binds 127.0.0.1 on free ports and works in a temporary workspace holding the scene it plays:
10 robots (random starts and goals) and 30 circle-crossing humans among the paper's obstacles (one
draw of ``paper_default``'s 15, fixed), every overlay on for every robot, the tick thread playing
at ``--speed`` x real time with episodes looping. While it plays:

- ``--http-clients`` threads (``httpx``) poll ``GET /api/state`` and, now and then, step, reset,
  change a robot's policy, or edit (add or delete an obstacle or a human, randomise); an edit
  restarts the episode paused, so the client that edited presses play again, as a user would;
- ``--viser-clients`` raw websocket clients of the scene connect, take the replay of the scene
  and some live frames, and disconnect, every few seconds.

Every response is checked against what its route may answer: a refusal the world gives on purpose
(an obstacle placed onto a body: 422, an entity another client deleted first: 404) is counted,
not an error; a 5xx, any other status, a timeout, a dropped connection, a non-finite position in
the state, or a scene client that gets no replay or no live frame is an error.

Prints a line every ``--report-every`` seconds (ticks per second in that window, requests,
errors, the server's resident memory), then the totals: requests served, errors, the slowest
response, ticks per second per window, resident memory at start and end. Targets: 0 errors,
every window after the warm-up >= 20 ticks/s, memory growth from the end of the warm-up to the
end < 10%. Exits 1 when one is missed. Bounded: it stops by itself after ``--minutes``.

Run: ``python bench/soak.py [--minutes 10] [--http-clients 20] [--viser-clients 3] [--json OUT]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

SCENARIO_NAME = "soak_10r_30h"
MIN_TICK_RATE = 20.0  # ticks/s, every window after the warm-up
MAX_RSS_GROWTH = 0.10  # from the end of the warm-up to the end
REQUEST_TIMEOUT_S = 10.0
TICK_SAMPLE_S = 0.25  # how often the server reads its tick times (it keeps the last 40)
EXTRA_OBSTACLES = 4  # editing clients add obstacles up to the scene's count plus this
MiB = 1 << 20

# What each operation's route may answer; anything else is an error. The 4xx listed are the
# world's deliberate refusals: a body placed onto another (422), an entity another client
# deleted first (404), a deletion the scene refuses (409), a draw that fails (422).
EXPECTED = {
    "state": {200},
    "step": {200},
    "play": {200, 422},
    "reset": {200, 422},
    "policy": {200, 422},
    "add_obstacle": {201, 422},
    "add_human": {201, 422},
    "delete_obstacle": {200, 404, 409},
    "delete_human": {200, 404, 409},
    "randomise": {200, 422},
}
EDITS = {"add_obstacle", "add_human", "delete_obstacle", "delete_human", "randomise"}  # these pause playback
# How often a client picks each operation: mostly reads, as the sandbox's page does.
WEIGHTS = {"state": 0.70, "step": 0.08, "reset": 0.03, "policy": 0.04, "obstacle": 0.07, "human": 0.07, "randomise": 0.01}


# ------------------------------------------------------------------------------ the server
def soak_scenario():
    """10 random robots and 30 circle-crossing humans among the paper's obstacles: one draw of
    ``paper_default``'s 15 random ones (0.2-0.8 m), kept fixed (drawn anew with 40 bodies they
    would not fit the schema's crowding bound)."""
    from hamron_app import editor

    from hamron.sim.scenario import Scenario, load_scenario

    paper = load_scenario("paper_default")
    drawn = editor.draw(paper, seed=0)
    obstacles = [{"x": float(x), "y": float(y), "radius": float(r)} for x, y, r in drawn.obstacles[0]]
    scenario = Scenario.model_validate(
        {
            "name": SCENARIO_NAME,
            "description": "Soak test: 10 robots, 30 circle-crossing humans, the paper's 15 obstacles (one draw, fixed).",
            "obstacles": {"fixed": obstacles},
            "humans": {"mode": "circle_crossing", "count": 30},
            "robots": {"count": 10},
        }
    )
    return editor.check_generation(editor.check_layout(scenario))


def all_overlays():
    from hamron_app.scene import Overlays

    return Overlays(
        lidar=True, lidar_hits=False, fov1=True, fov2=True, predictions=True, attention=True,
        hide_dropped=False, trails=True, goals=True, labels=True, all_robots=True,
    )  # fmt: skip


def serve(workspace: Path, port: int, viser_port: int, seconds: float) -> int:
    """The child process: the app on 127.0.0.1:``port`` over ``workspace``. Prints
    ``SOAK {"ticks": N, "clock": s}`` lines (ticks played so far) and stops after ``seconds``,
    or sooner when its stdin closes (the parent stopped or died)."""
    import torch
    import uvicorn
    from hamron_app.server import create_app

    torch.set_num_threads(1)  # as hamron-viz serve: small batches, one thread is faster on a busy CPU
    app = create_app(SCENARIO_NAME, workspace=workspace, viser_port=viser_port, overlays=all_overlays())
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="soak-uvicorn", daemon=True)
    thread.start()
    stopping = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stopping.set()), daemon=True).start()
    counter = TickCounter(app.state.sandbox)
    deadline = time.monotonic() + seconds
    last_print = 0.0
    while thread.is_alive() and not stopping.is_set() and time.monotonic() < deadline:
        counter.sample()
        if time.monotonic() - last_print >= 1.0:
            last_print = time.monotonic()
            print("SOAK " + json.dumps({"ticks": counter.ticks, "clock": time.perf_counter(), "missed": counter.maybe_missed}), flush=True)
        stopping.wait(TICK_SAMPLE_S)
    server.should_exit = True  # uvicorn's own way to stop a server from another thread
    thread.join(timeout=30)
    return 0


class TickCounter:
    """Counts the ticks the tick thread played, from ``Sandbox.tick_times`` (the times of the
    last 40 ticks, a list the sandbox replaces at each tick): sampled more often than 40 ticks
    take, every tick time is seen once."""

    def __init__(self, sandbox):
        self.sandbox = sandbox
        self.ticks = 0
        self.last = -math.inf  # the newest tick time counted
        self.maybe_missed = False  # a sample held only new ticks: some may have gone unseen

    def sample(self) -> None:
        times = list(self.sandbox.tick_times)
        new = [t for t in times if t > self.last]
        if new and len(new) == len(times) and self.ticks and len(times) >= 40:
            self.maybe_missed = True
        if new:
            self.ticks += len(new)
            self.last = new[-1]


# ------------------------------------------------------------------------------ the clients
@dataclass
class Tally:
    """What the clients saw (thread-safe)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    served: Counter = field(default_factory=Counter)  # op -> responses
    statuses: Counter = field(default_factory=Counter)  # (op, status) -> responses
    latencies: dict = field(default_factory=lambda: defaultdict(list))  # op -> seconds
    slowest: tuple[float, str] = (0.0, "")
    errors: Counter = field(default_factory=Counter)  # kind -> count
    error_samples: list[str] = field(default_factory=list)
    refusal_samples: dict = field(default_factory=dict)  # (op, status) -> the first answer's text
    viser_sessions: int = 0
    viser_messages: int = 0
    viser_bytes: int = 0

    def response(self, op: str, what: str, status: int, seconds: float) -> None:
        with self.lock:
            self.served[op] += 1
            self.statuses[(op, status)] += 1
            self.latencies[op].append(seconds)
            if seconds > self.slowest[0]:
                self.slowest = (seconds, f"{what} -> {status}")

    def refusal(self, op: str, status: int, text: str) -> None:
        with self.lock:
            self.refusal_samples.setdefault((op, status), text[:200])

    def error(self, kind: str, detail: str) -> None:
        with self.lock:
            self.errors[kind] += 1
            if len(self.error_samples) < 20:
                self.error_samples.append(f"{kind}: {detail[:300]}")

    def viser(self, messages: int, nbytes: int) -> None:
        with self.lock:
            self.viser_sessions += 1
            self.viser_messages += messages
            self.viser_bytes += nbytes

    def requests(self) -> int:
        with self.lock:
            return sum(self.served.values())

    def error_count(self) -> int:
        with self.lock:
            return sum(self.errors.values())


def finite_world(state: dict) -> bool:
    """Every position in a ``GET /api/state`` answer is a finite number (JSON writes NaN as null)."""
    points = [b["position"] for group in ("robots", "humans", "obstacles") for b in state[group]]
    return all(isinstance(v, int | float) and math.isfinite(v) for p in points for v in p)


class HttpClient(threading.Thread):
    """One user of the REST API: mostly polls the state, sometimes steps, resets, changes a
    policy or edits; waits ``wait_s`` (a range, seconds) between requests."""

    def __init__(self, k: int, base: str, tally: Tally, stop: threading.Event, policies: list[str], counts: dict, wait_s: tuple[float, float]):
        super().__init__(name=f"soak-http-{k}", daemon=True)
        self.rng = np.random.default_rng(1000 + k)
        self.base, self.tally, self.stop, self.policies, self.counts, self.wait_s = base, tally, stop, policies, counts, wait_s
        self.state: dict | None = None  # the last state this client read

    def run(self) -> None:
        import httpx

        ops, p = list(WEIGHTS), np.asarray(list(WEIGHTS.values()))
        with httpx.Client(base_url=self.base, timeout=REQUEST_TIMEOUT_S, trust_env=False) as http:
            self.http = http
            self.call("state", "GET", "/api/state")
            while not self.stop.wait(self.rng.uniform(*self.wait_s)):
                op = ops[self.rng.choice(len(ops), p=p / p.sum())]
                getattr(self, f"do_{op}")()

    def call(self, op: str, method: str, path: str, body: dict | None = None) -> dict | None:
        """One request; returns its JSON body when it succeeded (2xx)."""
        import httpx

        what = f"{method} {path}"
        t = time.perf_counter()
        try:
            r = self.http.request(method, path, json=body)
        except httpx.HTTPError as e:
            self.tally.error("connection", f"{what}: {type(e).__name__}: {e}")
            return None
        self.tally.response(op, what, r.status_code, time.perf_counter() - t)
        if r.status_code not in EXPECTED[op]:
            self.tally.error(f"http {r.status_code}", f"{what} {json.dumps(body)}: {r.text}")
            return None
        if r.status_code >= 300:
            self.tally.refusal(op, r.status_code, r.text)
            return None
        data = r.json()
        if op == "state":
            if not finite_world(data):
                self.tally.error("non-finite state", what)
            self.state = data
        elif op in EDITS:  # an edit restarts the episode paused: play on, as a user would
            self.call("play", "POST", "/api/sim/play")
        return data

    def do_state(self) -> None:
        self.call("state", "GET", "/api/state")

    def do_step(self) -> None:
        self.call("step", "POST", "/api/sim/step", {"steps": int(self.rng.integers(1, 6))})

    def do_reset(self) -> None:
        self.call("reset", "POST", "/api/sim/reset", {"seed": int(self.rng.integers(0, 1 << 20))})

    def do_policy(self) -> None:
        robots = len(self.state["robots"]) if self.state else 1
        body = {"robot": int(self.rng.integers(robots)), "policy": str(self.rng.choice(self.policies))}
        self.call("policy", "POST", "/api/policy", body)

    def do_randomise(self) -> None:
        self.call("randomise", "POST", "/api/scenario/randomise", {"seed": int(self.rng.integers(0, 1 << 20))})

    def do_obstacle(self) -> None:
        self.edit("obstacle", "obstacles", self.counts["obstacles"] + EXTRA_OBSTACLES)

    def do_human(self) -> None:
        self.edit("human", "humans", self.counts["humans"])

    def edit(self, kind: str, group: str, target: int) -> None:
        """Add one when the group has fewer than ``target`` (the last state this client read),
        else delete one: the scene stays about as crowded as it started."""
        have = len(self.state[group]) if self.state else target
        if have >= target:
            self.call(f"delete_{kind}", "DELETE", f"/api/entities/{kind}/{int(self.rng.integers(have))}")
            return
        half = (self.state["arena_size"] if self.state else 12.0) / 2 - 0.8
        x, y, gx, gy = (round(float(v), 3) for v in self.rng.uniform(-half, half, 4))
        if kind == "obstacle":
            body = {"kind": "obstacle", "x": x, "y": y, "radius": round(float(self.rng.uniform(0.2, 0.5)), 3)}
        else:
            body = {"kind": "human", "start": [x, y], "goal": [gx, gy]}
        self.call(f"add_{kind}", "POST", "/api/entities", body)


class ViserClient(threading.Thread):
    """A raw websocket client of the viser scene (viser's private wire protocol, pinned with
    viser): connects, sends a camera (as the browser does first), reads the scene's replay and
    ``hold_s`` seconds of live frames, disconnects, waits ``gap_s``, and again."""

    def __init__(self, k: int, url: str, tally: Tally, stop: threading.Event, hold_s: tuple[float, float], gap_s: tuple[float, float]):
        super().__init__(name=f"soak-viser-{k}", daemon=True)
        self.rng = np.random.default_rng(2000 + k)
        self.url, self.tally, self.stop, self.hold_s, self.gap_s = url, tally, stop, hold_s, gap_s

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                self.session(self.rng.uniform(*self.hold_s))
            except Exception as e:  # a refused or dropped connection, a bad frame
                self.tally.error("viser", f"{type(e).__name__}: {e}")
            self.stop.wait(self.rng.uniform(*self.gap_s))

    def session(self, hold: float) -> None:
        import msgspec
        import viser
        import zstandard
        from viser import _messages
        from websockets.sync.client import connect

        camera = _messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -0.01, 14.0), fov=math.radians(30.0), near=0.01, far=1000.0,
            image_height=800, image_width=1280, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
        )  # fmt: skip
        unzip = zstandard.ZstdDecompressor()
        replayed, live, nbytes, messages = False, 0, 0, 0
        with connect(self.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, compression=None, proxy=None, open_timeout=10) as ws:
            ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
            end = time.monotonic() + hold
            while (left := end - time.monotonic()) > 0:
                try:
                    raw = ws.recv(timeout=left)
                except TimeoutError:
                    break
                nbytes += len(raw)
                # [8 B] msgpack size, [8 B] compressed size, the zstd-compressed msgpack, then raw buffers.
                size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
                window = msgspec.msgpack.decode(unzip.decompress(raw[16 : 16 + packed], max_output_size=size))
                for m in window["messages"]:
                    messages += 1
                    if m["type"] == "ReplayDoneMessage":
                        replayed = True
                    elif replayed:
                        live += 1
        if not replayed:
            raise RuntimeError(f"no end of replay within {hold:.1f} s ({messages} messages)")
        if not live:
            raise RuntimeError(f"no live frame within {hold:.1f} s after the replay")
        self.tally.viser(messages, nbytes)


# ------------------------------------------------------------------------------ the driver
class ServerProcess:
    """The child process running :func:`serve`; reads its tick lines and its memory."""

    def __init__(self, seconds: float, log: Path):
        import psutil

        from hamron.ports import free_port
        from hamron.sim.scenario import save_scenario

        self.workspace = Path(tempfile.mkdtemp(prefix="hamron-soak-"))
        save_scenario(soak_scenario(), self.workspace / "scenarios")
        self.port = free_port()
        args = ["serve", str(self.workspace), str(self.port), str(free_port()), str(seconds)]
        self.log = log.open("w")
        self.proc = subprocess.Popen([sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log, text=True)
        self.ps = psutil.Process(self.proc.pid)
        self.ticks: list[tuple[float, int]] = []  # (server clock, ticks so far)
        self.missed = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("SOAK "):
                d = json.loads(line[5:])
                self.ticks.append((d["clock"], d["ticks"]))
                self.missed |= d["missed"]

    def rss(self) -> int:
        return self.ps.memory_info().rss

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int | None:
        self.proc.stdin.close()  # the child's signal to stop
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=10)
        finally:
            self.log.close()
            shutil.rmtree(self.workspace, ignore_errors=True)  # the temporary workspace goes with the server


@dataclass
class Window:
    start_s: float  # since the start of the soak
    end_s: float
    tick_rate: float  # ticks played per second of the window
    requests: int  # answered in the window
    errors: int  # so far
    rss: int  # bytes, at the window's end


def tick_rate_between(samples: list[tuple[float, int]], a: int, b: int) -> float:
    """Ticks per second between the server's samples ``a`` and ``b`` (indices)."""
    (t0, n0), (t1, n1) = samples[a], samples[b]
    return (n1 - n0) / (t1 - t0) if t1 > t0 else float("nan")


def wait_until_up(server: ServerProcess, timeout: float) -> None:
    from hamron.ports import listening

    deadline = time.monotonic() + timeout
    while not (listening("127.0.0.1", server.port) and server.ticks):
        if not server.alive() or time.monotonic() > deadline:
            raise RuntimeError("the server did not start")
        time.sleep(0.2)


def percentile_ms(xs: list[float], q: float) -> float:
    return 1e3 * float(np.percentile(xs, q)) if xs else float("nan")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["serve"]:  # the child process
        workspace, port, viser_port, seconds = argv[1:5]
        return serve(Path(workspace), int(port), int(viser_port), float(seconds))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the soak, warm-up included")
    ap.add_argument("--warmup-s", type=float, default=30.0, help="seconds of load before memory and tick rate count")
    ap.add_argument("--http-clients", type=int, default=20)
    ap.add_argument("--viser-clients", type=int, default=3)
    ap.add_argument("--speed", type=float, default=10.0, help="playback speed (x real time; dt 0.25 s, so 4 x speed ticks/s asked)")
    ap.add_argument("--wait-s", type=float, nargs=2, default=(0.2, 1.0), metavar=("MIN", "MAX"), help="a client's wait between requests")
    ap.add_argument("--report-every", type=float, default=30.0, help="seconds per printed window")
    ap.add_argument("--min-tick-rate", type=float, default=MIN_TICK_RATE, help="target: ticks/s of every window after the warm-up")
    ap.add_argument("--max-rss-growth", type=float, default=MAX_RSS_GROWTH, help="target: resident memory growth after the warm-up (fraction)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    duration = 60.0 * args.minutes
    if not 0 <= args.warmup_s < duration:
        ap.error("--warmup-s must be shorter than the soak")

    import httpx

    log = Path(tempfile.mkdtemp(prefix="hamron-soak-log-")) / "server.log"
    server = ServerProcess(duration + 120.0, log)
    print(f"soak: {SCENARIO_NAME} (10 robots, 30 humans, 15 obstacles), every overlay for every robot, speed {args.speed:g}x; "
          f"{args.http_clients} HTTP clients, {args.viser_clients} viser clients; {args.minutes:g} min (warm-up {args.warmup_s:g} s)")  # fmt: skip
    print(f"server pid {server.proc.pid}, workspace {server.workspace}, log {log}", flush=True)
    tally, stop = Tally(), threading.Event()
    clients: list[threading.Thread] = []
    windows: list[Window] = []
    try:
        wait_until_up(server, timeout=180.0)
        base = f"http://127.0.0.1:{server.port}"
        with httpx.Client(base_url=base, timeout=REQUEST_TIMEOUT_S, trust_env=False) as api:
            info = api.get("/api/info").raise_for_status().json()
            pols = api.get("/api/policies").raise_for_status().json()
            start_state = api.get("/api/state").raise_for_status().json()
            api.post("/api/sim/settings", json={"speed": args.speed, "loop": True}).raise_for_status()
            api.post("/api/sim/play").raise_for_status()
        counts = {"obstacles": len(start_state["obstacles"]), "humans": len(start_state["humans"])}
        # Robots mostly keep a learned policy (its attention edges are the heaviest overlay).
        policies = [pols["best"], pols["best"], "orca", "social_force", "straight"]
        print(f"policies: {pols['best']} (best), orca, social_force, straight; scene at {info['viser_url']}")
        rss_start = server.rss()
        t0 = time.monotonic()
        clients += [HttpClient(k, base, tally, stop, policies, counts, tuple(args.wait_s)) for k in range(args.http_clients)]
        clients += [ViserClient(k, f"ws://127.0.0.1:{info['viser_port']}", tally, stop, (2.0, 5.0), (0.5, 2.0)) for k in range(args.viser_clients)]
        for c in clients:
            c.start()
            time.sleep(0.05)  # staggered, not all in the same millisecond
        bounds = [args.warmup_s + k * args.report_every for k in range(int((duration - args.warmup_s) // args.report_every) + 1)]
        bounds = [0.0, *bounds] if args.warmup_s > 0 else bounds
        if bounds[-1] < duration - 1.0:
            bounds.append(duration)
        mark, requests_before, rss_warm = len(server.ticks) - 1, 0, rss_start
        for a, b in zip(bounds, bounds[1:], strict=False):
            while time.monotonic() - t0 < b:
                if not server.alive():
                    raise RuntimeError(f"the server exited ({server.proc.returncode})")
                time.sleep(0.2)
            now_mark, rss, served = len(server.ticks) - 1, server.rss(), tally.requests()
            w = Window(a, b, tick_rate_between(server.ticks, mark, now_mark), served - requests_before, tally.error_count(), rss)
            windows.append(w)
            mark, requests_before = now_mark, served
            if a == 0.0 and args.warmup_s > 0:
                rss_warm = rss
            label = "warm-up" if a < args.warmup_s else f"{a:5.0f}-{b:<5.0f}s"
            print(f"[{label:>12}] ticks/s {w.tick_rate:6.1f}   requests {w.requests:6d} ({w.requests / (b - a):5.1f}/s)   "
                  f"errors {w.errors}   server memory {rss / MiB:7.1f} MiB   viser sessions {tally.viser_sessions}", flush=True)  # fmt: skip
        with httpx.Client(base_url=base, timeout=REQUEST_TIMEOUT_S, trust_env=False) as api:
            end_state = api.get("/api/state").json()
        if not finite_world(end_state):
            tally.error("non-finite state", "the final GET /api/state")
    except Exception as e:  # the server died or did not start: an error, reported below
        tally.error("soak", f"{type(e).__name__}: {e}")
    finally:
        stop.set()
        for c in clients:
            c.join(timeout=REQUEST_TIMEOUT_S + 6.0)
        rss_end = server.rss() if server.alive() else 0
        code = server.stop()
    server_text = log.read_text(errors="replace")
    tracebacks = server_text.count("Traceback")
    if tracebacks:
        tally.error("server traceback", server_text[-2000:])
    if code not in (0, None):
        tally.error("server exit", f"exit status {code}")
    status = report(args, tally, windows, rss_start, rss_warm, rss_end, server.missed)
    if status == 0:
        shutil.rmtree(log.parent, ignore_errors=True)
    else:
        print(f"server log kept: {log}")
    return status


def report(args, tally: Tally, windows: list[Window], rss_start: int, rss_warm: int, rss_end: int, missed: bool) -> int:
    """Print the totals and the verdict; write them as JSON with ``--json``. Returns the exit status."""
    measured = [w for w in windows if w.start_s >= args.warmup_s]
    rates = [w.tick_rate for w in measured]
    growth = (rss_end - rss_warm) / rss_warm if rss_warm and rss_end else float("nan")
    refused = {f"{op} {st}": n for (op, st), n in sorted(tally.statuses.items()) if st >= 400}
    accepted = Counter({op: n for (op, st), n in tally.statuses.items() if st < 300})
    every = [x for xs in tally.latencies.values() for x in xs]
    print(f"\nrequests served: {tally.requests()} ({', '.join(f'{op} {n}' for op, n in sorted(tally.served.items()))})")
    print(f"deliberate refusals (4xx, not errors): {sum(refused.values())} ({', '.join(f'{k}: {n}' for k, n in refused.items()) or 'none'})")
    for (op, st), text in sorted(tally.refusal_samples.items()):
        print(f"  e.g. {op} {st}: {text}")
    print(f"errors: {tally.error_count()} {dict(tally.errors) or ''}")
    for s in tally.error_samples:
        print(f"  {s}")
    print(f"slowest response: {1e3 * tally.slowest[0]:.1f} ms ({tally.slowest[1]}); p99 {percentile_ms(every, 99):.1f} ms, median {percentile_ms(every, 50):.1f} ms")
    for op in sorted(tally.latencies):
        xs = tally.latencies[op]
        print(f"  {op:<16} {len(xs):7d} requests   median {percentile_ms(xs, 50):6.1f} ms   p99 {percentile_ms(xs, 99):6.1f} ms   max {1e3 * max(xs):6.1f} ms")
    print(f"ticks/s per window after the warm-up: {', '.join(f'{r:.1f}' for r in rates) or 'none'} (min {min(rates, default=float('nan')):.1f}; asked {4 * args.speed:g})")
    if missed:
        print("  (some samples of the tick times held only new ticks: ticks may have gone uncounted, so the rates are lower bounds)")
    print(f"server memory: {rss_start / MiB:.1f} MiB at start, {rss_warm / MiB:.1f} MiB after the warm-up, {rss_end / MiB:.1f} MiB at the end (growth {100 * growth:+.1f}%)")
    print(f"viser clients: {tally.viser_sessions} sessions, {tally.viser_messages} messages, {tally.viser_bytes / MiB:.1f} MiB received")
    checks = {
        "no errors": tally.error_count() == 0,
        f"ticks/s >= {args.min_tick_rate:g} in every window": bool(rates) and min(rates) >= args.min_tick_rate,
        f"memory growth < {100 * args.max_rss_growth:g}%": math.isfinite(growth) and growth < args.max_rss_growth,
    }
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    if args.json is not None:
        args.json.write_text(json.dumps({
            "requests": tally.requests(), "served": dict(tally.served), "accepted": dict(accepted), "refused": refused,
            "errors": tally.error_count(), "error_kinds": dict(tally.errors), "error_samples": tally.error_samples,
            "slowest_ms": 1e3 * tally.slowest[0], "slowest": tally.slowest[1], "p99_ms": percentile_ms(every, 99),
            "windows": [w.__dict__ for w in windows], "tick_rates": rates, "ticks_maybe_missed": missed,
            "rss_start": rss_start, "rss_warm": rss_warm, "rss_end": rss_end, "rss_growth": growth,
            "viser_sessions": tally.viser_sessions, "viser_messages": tally.viser_messages, "checks": checks,
        }, indent=2))  # fmt: skip
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
