"""``hamron-viz``: the browser sandbox.

    hamron-viz serve [--scenario NAME|FILE] [--policy NAME] [--walls-policy NAME|none] [--workspace DIR] [--host 127.0.0.1] [--port 8000] [--viser-port 8080]
    hamron-viz screenshot [--out docs/sandbox.png] [--scenario NAME] [--policy NAME] [--workspace DIR] [--steps N] [--tab Editor] [--waypoints]
    hamron-viz review PATH.rrd [--web-port N]

The workspace (default: the current folder) holds the user's scenarios/, checkpoints/, runs/ and
recordings/; the shipped scenarios and checkpoints are listed beside them, read-only.
"""

from __future__ import annotations

import argparse
import os
import sys

from hamron.train.cli import parse_steps

from .runs import DEFAULT_NICE


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hamron-viz", description="The hamron browser sandbox.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="serve the sandbox: the REST API and landing page, and the viser scene")
    s.add_argument("--scenario", default="paper_default", help="scenario name (shipped, or WORKSPACE/scenarios/NAME.json) or JSON file")
    s.add_argument("--policy", default=None, help="policy of every robot: straight, social_force, orca or a checkpoint name (default: the best checkpoint, or --walls-policy where the scene has walls)")
    s.add_argument(
        "--walls-policy", default=None, metavar="NAME",
        help=(
            "policy of the robots left on the default where the scene has walls (walls, a procedural layout, polygon or box obstacles):"
            " default hamron_generalist_3r (app.catalog.DEFAULT_WALLS_POLICY; the best checkpoint runs in its place while it is missing);"
            " none: the best checkpoint everywhere"
        ),
    )  # fmt: skip
    s.add_argument("--workspace", default=None, metavar="DIR", help="folder of your scenarios/, checkpoints/, runs/ and recordings/ (default: the current folder)")
    s.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only; any other address makes writes need a token)")
    s.add_argument("--token", default=None, help="token that write requests must carry (Authorization: Bearer TOKEN); default: a random one when --host is not a loopback address")
    s.add_argument("--port", type=int, default=8000, help="port of the API and landing page")
    s.add_argument("--viser-port", type=int, default=8080, help="port of the viser scene (the next free one if taken)")
    s.add_argument("--play", action="store_true", help="start playing at once")
    s.add_argument("--max-runs", type=int, default=1, help="training runs (Train tab, /api/runs) that may train at once (default 1: one per spare core of a 2-core machine)")
    s.add_argument("--run-nice", type=int, default=DEFAULT_NICE, help=f"CPU priority of the training runs it starts, 0-19 (default {DEFAULT_NICE}: the scene keeps its frame rate)")
    sh = sub.add_parser("screenshot", help="save a screenshot of the sandbox (headless chromium), e.g. docs/sandbox.png")
    sh.add_argument("--out", default="docs/sandbox.png", help="PNG file to write")
    sh.add_argument("--scenario", default="paper_default", help="scenario name or JSON file")
    sh.add_argument("--policy", default=None, help="policy of every robot (default: the best shipped one)")
    sh.add_argument("--workspace", default=None, metavar="DIR", help="folder of your scenarios/ and checkpoints/ (default: the current folder)")
    sh.add_argument("--steps", type=int, default=14, help="steps to play before the shot")
    sh.add_argument("--seed", type=int, default=0)
    sh.add_argument("--all-robots", action="store_true", help="overlays for every robot, not only the selected one")
    sh.add_argument("--tab", default="Run", help="the GUI tab shown (Run, Overlays, Editor, Scenario, Train)")
    sh.add_argument("--waypoints", action="store_true", help="turn Global waypoints on (the planner for every policy; its paths drawn)")
    sh.add_argument(
        "--train", type=parse_steps, default=None, metavar="STEPS",
        help="instead: start a run of STEPS from the Train tab, shoot the tab (--out), then the run's recording in Rerun (--review-out)",
    )  # fmt: skip
    sh.add_argument("--review-out", default="docs/rerun_review.png", help="with --train: the Rerun picture")
    rv = sub.add_parser("review", help="open a Rerun recording (.rrd) in the local Rerun web viewer (127.0.0.1) until Ctrl-C")
    rv.add_argument("path", help="the recording, e.g. runs/NAME/train.rrd or recordings/NAME.rrd")
    rv.add_argument("--web-port", type=int, default=0, help="port of the web viewer page (default: a free one)")
    return p


def exposure_warning(host: str, port: int, viser_port: int) -> str:
    bar = "!" * 78
    return "\n".join([
        bar,
        f"WARNING: bound to {host}: the scene (port {viser_port}) and the API (port {port}) are reachable",
        "from the network, not only from this machine. API writes need the token printed below;",
        "the viser scene has no authentication: anyone who reaches it can watch and edit the scene.",
        "Use --host 127.0.0.1 (the default) to keep the sandbox to this machine.",
        bar,
    ])  # fmt: skip


def cmd_screenshot(args) -> int:
    import torch

    from .shots import screenshot, training_screenshots

    torch.set_num_threads(1)
    if args.train is not None:
        outs = training_screenshots(args.out, args.review_out, args.scenario, args.train, args.workspace)
        print("wrote " + ", ".join(map(str, outs)))
        return 0
    out = screenshot(args.out, args.scenario, args.policy, args.workspace, steps=args.steps, seed=args.seed, all_robots=args.all_robots, tab=args.tab, waypoints=args.waypoints)
    print(f"wrote {out}")
    return 0


def cmd_serve(args) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch
    import uvicorn

    from hamron.sim.scenario import ScenarioError

    from .auth import is_loopback, new_token
    from .server import create_app

    torch.set_num_threads(1)  # small batches: one thread is faster on a busy CPU
    exposed = not is_loopback(args.host)
    token = args.token or (new_token() if exposed else None)
    try:
        app = create_app(
            args.scenario, policy=args.policy, seed=args.seed, host=args.host, viser_port=args.viser_port,
            workspace=args.workspace, autoplay=args.play, token=token, max_runs=args.max_runs, run_nice=args.run_nice,
            **({} if args.walls_policy is None else {"walls_policy": args.walls_policy}),
        )  # fmt: skip
    except (ScenarioError, ValueError, KeyError) as e:
        print(f"hamron-viz: {e}", file=sys.stderr)
        return 2
    if exposed:
        print(exposure_warning(args.host, args.port, args.viser_port), file=sys.stderr, flush=True)
    if token is not None:
        print(f"hamron sandbox: write requests need the header  Authorization: Bearer {token}", flush=True)

    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning")
    server = uvicorn.Server(config)
    orig_startup = server.startup

    async def startup(*a, **kw):
        await orig_startup(*a, **kw)
        if server.started:
            host = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
            sb = app.state.sandbox
            print(f"hamron sandbox: {sb.scenario.name}, {sb.sim.R} robots running {', '.join(sorted(set(sb.policy_specs)))}", flush=True)
            print(f"  scene (viser):        http://{host}:{app.state.viser_port}", flush=True)
            print(f"  workspace:            {app.state.catalog.workspace.root}", flush=True)
            if sb.walls_note is not None:
                print(f"  note: {sb.walls_note}", flush=True)
            print(f"  landing page and API: http://{host}:{args.port}/  (OpenAPI: http://{host}:{args.port}/docs)", flush=True)

    server.startup = startup
    try:
        server.run()
    except KeyboardInterrupt:  # uvicorn re-raises the Ctrl-C it handled, after a clean shutdown
        pass
    return 0


def cmd_review(args) -> int:
    import signal
    import threading

    from hamron.recording.review import ViewerHub, check_recording

    try:
        path = check_recording(args.path)
        hub = ViewerHub(web_port=args.web_port)
    except (OSError, ValueError) as e:
        print(f"hamron-viz review: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            url = hub.open(path)
        except RuntimeError as e:  # the viewer did not start (a busy --web-port, ...)
            print(f"hamron-viz review: {e}", file=sys.stderr)
            return 2
        print(f"Rerun viewer for {path}:\n  {url}\n(Ctrl-C to stop)", flush=True)
        while not stop.wait(0.5):
            if not hub.processes:
                print("hamron-viz review: the Rerun viewer process exited", file=sys.stderr)
                return 1
        return 0
    finally:
        hub.close()
        for s, handler in previous.items():
            signal.signal(s, handler)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "serve":
        return cmd_serve(args)
    if args.command == "screenshot":
        return cmd_screenshot(args)
    if args.command == "review":
        return cmd_review(args)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
