"""The sandbox in a real browser: Debian's chromium driven by Playwright against the real server.

The test fails (it does not skip) when chromium is missing: CI installs it (``.ci/run``).
Screenshots are kept under ``test-artifacts/`` (git-ignored).
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from hamron_app.shots import CHROMIUM, launch_chromium, open_scene

from .conftest import free_port

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@contextlib.contextmanager
def serving(app):
    """``app`` under uvicorn in a thread on a free port (its lifespan runs: viser, the tick
    thread); yields its base URL."""
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@pytest.fixture
def live_server(workspace):
    """The real app on paper_default, robots on ORCA."""
    from hamron_app.server import create_app

    app = create_app("paper_default", policy="orca", viser_port=free_port(), workspace=workspace)
    with serving(app) as base:
        yield app, base


def project(camera, point) -> tuple[float, float]:
    """Pixel (in the camera's image) of a world point: viser's cameras follow OpenCV's convention
    (x right, y down, z forward), ``wxyz`` rotates camera to world, ``fov`` is vertical."""
    import viser.transforms as tf

    R = tf.SO3(np.asarray(camera.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(point, float) - np.asarray(camera.position))
    assert pc[2] > 0, "the point is behind the camera"
    f = (camera.image_height / 2) / np.tan(camera.fov / 2)
    return camera.image_width / 2 + f * pc[0] / pc[2], camera.image_height / 2 + f * pc[1] / pc[2]


def open_and_project(ctx, api: httpx.Client, viser_server, points) -> tuple[object, list[tuple[int, int]]]:
    """Open the scene in ``ctx`` and wait for its viser client; the page and the page pixel
    (x, y) where each world point (x, y, z) shows through that client's camera."""
    page = open_scene(ctx, api.get("/api/info").json()["viser_url"])
    client = wait_for(lambda: next(iter(viser_server.get_clients().values()), None), 30, "the viser client")
    wait_for(lambda: client.camera.image_width > 0, 30, "the client's camera")
    box = page.locator("canvas").nth(1).bounding_box()
    assert box is not None and box["width"] > 100
    cam = client.camera
    pixels = []
    for point in points:
        u, v = project(cam, point)
        pixels.append((round(box["x"] + u * box["width"] / cam.image_width), round(box["y"] + v * box["height"] / cam.image_height)))
    return page, pixels


def clear_spot(state: dict, radius: float) -> tuple[float, float]:
    """A point in the lower right quarter of the arena (away from the notifications, top left),
    clear of every body and goal."""
    bodies = [(o["position"], o["radius"]) for o in state["obstacles"]]
    for h in state["humans"]:
        bodies += [(h["position"], h["radius"]), (h["goal"], h["radius"])]
    for r in state["robots"]:
        bodies += [(r["position"], r["radius"]), (r["goal"], r["radius"])]
    for y in np.arange(-1.5, -4.6, -0.25):
        for x in np.arange(1.0, 4.6, 0.25):
            if all(np.hypot(x - p[0], y - p[1]) > r + radius + 0.3 for p, r in bodies):
                return float(x), float(y)
    raise AssertionError("no clear spot in the lower right quarter")


def state_if(api: httpx.Client, cond):
    s = api.get("/api/state").json()
    return s if cond(s) else None


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_browser_places_an_obstacle_and_plays(live_server):
    assert CHROMIUM.exists(), "Debian chromium is missing: apt-get install -y chromium (CI's .ci/run installs it)"
    from playwright.sync_api import sync_playwright

    app, base = live_server
    api = httpx.Client(base_url=base, timeout=10)
    viser_server = app.state.viser
    viser_url = api.get("/api/info").json()["viser_url"]
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = launch_chromium(pw, profile, 1280, 800)
        try:
            page = open_scene(ctx, viser_url)
            page.set_default_timeout(30_000)
            client = wait_for(lambda: next(iter(viser_server.get_clients().values()), None), 30, "the viser client")
            page.get_by_role("button", name="Play").wait_for()
            wait_for(lambda: client.camera.image_width > 0, 30, "the client's camera")
            time.sleep(2.0)  # let the first frames render
            page.screenshot(path=str(ARTIFACTS / "sandbox_browser_connected.png"))

            # The "add obstacle" tool, then a click on the ground at a known world point.
            page.get_by_role("tab", name="Editor").click()
            page.get_by_role("button", name="Add obstacle").click()
            wait_for(lambda: app.state.gui.tools.tool == "obstacle", 10, "the obstacle tool")
            state = api.get("/api/state").json()
            n_before = len(state["obstacles"])
            target = clear_spot(state, app.state.gui.tools.radius)
            u, v = project(client.camera, (*target, 0.0))
            box = page.locator("canvas").nth(1).bounding_box()
            assert box is not None and box["width"] > 100
            px = box["x"] + u * box["width"] / client.camera.image_width
            py = box["y"] + v * box["height"] / client.camera.image_height
            assert box["x"] <= px <= box["x"] + box["width"] and box["y"] <= py <= box["y"] + box["height"]
            page.mouse.click(px, py)
            state = wait_for(lambda: state_if(api, lambda s: len(s["obstacles"]) > n_before), 20, "the clicked obstacle")
            placed = state["obstacles"][-1]
            err = float(np.hypot(placed["position"][0] - target[0], placed["position"][1] - target[1]))
            assert err < 0.2, f"obstacle at {placed['position']}, clicked at {target} (error {err:.3f} m)"
            assert placed["radius"] == pytest.approx(app.state.gui.tools.radius)
            sb = app.state.sandbox
            assert tuple(sb.state.obstacles[0, -1, :2]) == pytest.approx(placed["position"], abs=1e-3)

            # Play: the robots move.
            page.get_by_role("tab", name="Run").click()
            start = np.array([r["position"] for r in state["robots"]])
            page.get_by_role("button", name="Play").click()
            moved = wait_for(lambda: state_if(api, lambda s: s["metrics"]["t"] >= 4), 30, "playback")
            assert moved["playing"] or moved["metrics"]["episode_over"]
            now = np.array([r["position"] for r in moved["robots"]])
            assert np.linalg.norm(now - start, axis=1).max() > 0.5
            time.sleep(0.5)
            page.screenshot(path=str(ARTIFACTS / "sandbox_browser_playing.png"))
        finally:
            ctx.close()


@pytest.fixture
def training_server(workspace):
    """The real app under uvicorn on open_crossing (small: fast updates), runs at nice 10 and
    streaming to the live Rerun viewer; every run still alive at the end is killed."""
    import os
    import signal

    from hamron_app.server import create_app

    app = create_app("open_crossing", policy="orca", viser_port=free_port(), workspace=workspace)
    with serving(app) as base:
        try:
            yield app, base
        finally:
            for st in app.state.runs.statuses():
                if st.alive and st.pid:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(st.pid, signal.SIGKILL)


def not_flat(page, shot: Path, timeout: float = 60.0) -> float:
    """Screenshot ``page`` until it is not one flat colour; the share of its commonest colour."""
    from PIL import Image

    deadline = time.monotonic() + timeout
    while True:
        page.screenshot(path=str(shot))
        img = np.asarray(Image.open(shot).convert("RGB"))
        _, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
        share = counts.max() / counts.sum()
        if share < 0.97 or time.monotonic() > deadline:
            return share
        time.sleep(1.0)


def test_browser_trains_from_the_train_tab_and_opens_rerun(training_server):
    """Start a run from the Train tab, see its step count advance in the GUI, open its live Rerun
    viewer (a drawn canvas), then open its recording from the landing page."""
    assert CHROMIUM.exists(), "Debian chromium is missing: apt-get install -y chromium (CI's .ci/run installs it)"
    import re

    from playwright.sync_api import sync_playwright

    app, base = training_server
    api = httpx.Client(base_url=base, timeout=30)
    viser_url = api.get("/api/info").json()["viser_url"]
    panel = app.state.gui.train
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = launch_chromium(pw, profile, 1280, 860)
        try:
            page = open_scene(ctx, viser_url)
            page.set_default_timeout(30_000)
            page.get_by_role("tab", name="Train").click()
            # Two updates of the default settings (64 environments x 32 steps x 3 robots each).
            row = page.locator("div.mantine-Flex-root", has=page.locator("label", has_text="Steps"))
            steps = row.locator("input")
            steps.fill("12k")
            steps.press("Enter")
            wait_for(lambda: panel.steps.value == "12k", 10, "the steps typed in the browser")
            page.get_by_role("button", name="Train").click()
            run = wait_for(lambda: next(iter(api.get("/api/runs").json()), None), 30, "the run the Train button started")
            name = run["name"]
            assert run["status"] == "running" and run["launched_by_sandbox"]
            # The step count advances in the GUI (the tab re-reads progress.json about once a second).
            progress = re.compile(r"step ([\d,]+) / 12,288")
            shown = page.get_by_text(progress)
            shown.wait_for(timeout=240_000)
            first = int(progress.search(shown.inner_text()).group(1).replace(",", ""))
            assert first > 0
            page.screenshot(path=str(ARTIFACTS / "sandbox_train_tab.png"))
            done = wait_for(lambda: state_if_run(api, name, lambda r: r["status"] != "running"), 300, "the run to finish")
            assert done["status"] == "finished" and done["step"] == 12_288, done
            page.get_by_text("step 12,288 / 12,288").wait_for(timeout=30_000)

            # Its live Rerun viewer: the link in the tab opens a page that draws.
            link = page.get_by_role("link", name="Live Rerun viewer")
            viewer_url = link.get_attribute("href")
            assert viewer_url == done["viewer_url"] and viewer_url.startswith("http://127.0.0.1:")
            viewer = ctx.new_page()
            viewer.goto(viewer_url)
            viewer.wait_for_selector("canvas", timeout=60_000)
            share = not_flat(viewer, ARTIFACTS / "rerun_live.png")
            assert share < 0.97, f"the live viewer page is one flat colour ({share:.3f})"

            # The landing page lists the run and its recording; "Open" serves it in the viewer.
            landing = ctx.new_page()
            landing.goto(base + "/")
            landing.get_by_role("cell", name=name, exact=True).wait_for()
            rrd = f"runs/{name}/train.rrd"
            row = landing.get_by_role("row").filter(has_text=rrd)
            row.get_by_role("button", name="Open").click()
            landing.locator("#viewer-link").wait_for(timeout=60_000)
            review_url = landing.locator("#viewer-link").get_attribute("href")
            assert review_url.startswith("http://127.0.0.1:") and "train.rrd" in review_url
            review = ctx.new_page()
            review.goto(review_url)
            review.wait_for_selector("canvas", timeout=60_000)
            share = not_flat(review, ARTIFACTS / "rerun_review_train.png")
            assert share < 0.97, f"the recording's viewer page is one flat colour ({share:.3f})"
        finally:
            ctx.close()


def state_if_run(api: httpx.Client, name: str, cond):
    r = api.get(f"/api/runs/{name}").json()
    return r if cond(r) else None


@pytest.fixture
def office_server(workspace):
    """The real app on office (fixed polygons and boxes, two random boxes), robots on ORCA."""
    from hamron_app.server import create_app

    app = create_app("office", policy="orca", viser_port=free_port(), workspace=workspace)
    with serving(app) as base:
        yield app, base


def test_browser_draws_the_office_polygons(office_server):
    """Each polygon obstacle of office is drawn: a point on its top face shows the shade of a
    circular obstacle's top in the browser's picture, and another colour once the polygon mesh
    is hidden."""
    assert CHROMIUM.exists(), "Debian chromium is missing: apt-get install -y chromium (CI's .ci/run installs it)"
    import shapely
    from hamron_app.scene import OBSTACLE_HEIGHT
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from hamron.palette import GROUND

    app, base = office_server
    api = httpx.Client(base_url=base, timeout=10)
    viser_server, scene, sb = app.state.viser, app.state.scene, app.state.sandbox
    # Nothing drawn over the furniture: overlays off (the world stays paused at its start).
    scene.set_overlays(lidar=False, fov1=False, predictions=False, attention=False, trails=False, goals=False, labels=False)
    rings = sb.sim.polygons(sb.state, 0)
    assert len(rings) == 9 and len(scene.h["polygons"]) == 2
    inside = [shapely.Polygon(r).point_on_surface() for r in rings]
    inside.append(shapely.Point(sb.state.obstacles[0, 0, :2]))  # the top of a circular obstacle, last
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = launch_chromium(pw, profile, 1280, 800)
        try:
            page, pixels = open_and_project(ctx, api, viser_server, [(p.x, p.y, OBSTACLE_HEIGHT) for p in inside])

            def colours(name: str) -> np.ndarray:
                time.sleep(3.0)  # SwiftShader draws a changed scene within a second or two
                page.screenshot(path=str(ARTIFACTS / name))
                img = np.asarray(Image.open(ARTIFACTS / name).convert("RGB")).astype(int)
                return np.array([img[y, x] for x, y in pixels])  # [G, 3]

            shown = colours("office_polygons_shown.png")
            mesh, outline = scene.h["polygons"]
            mesh.visible = outline.visible = False
            hidden = colours("office_polygons_hidden.png")
        finally:
            ctx.close()
    circle, shown, hidden = shown[-1], shown[:-1], hidden[:-1]
    assert np.abs(circle - np.asarray(GROUND)).sum() > 40, circle  # the circle's top is not the ground
    # Every polygon's top is drawn in the circles' shade (a body may stand in front of one).
    assert (np.abs(shown - circle).sum(1) < 30).sum() >= len(rings) - 1, (shown, circle)
    # ... and it was the polygon mesh: hidden, the same pixels show something else.
    assert (np.abs(shown - hidden).sum(1) > 40).sum() >= len(rings) - 1, (shown, hidden)


@pytest.fixture
def doorway_server(workspace):
    """The real app on doorway, robots on ORCA, Global waypoints on (the world paused at its start)."""
    from hamron_app.server import create_app

    app = create_app("doorway", policy="orca", viser_port=free_port(), workspace=workspace)
    with serving(app) as base:
        app.state.sandbox.set_waypoints(True)
        yield app, base


def test_browser_draws_the_planned_paths_on_doorway(doorway_server):
    """With Global waypoints on, points along each robot's planned path show the path's colour
    in the browser's picture, and another colour once the path node is hidden."""
    assert CHROMIUM.exists(), "Debian chromium is missing: apt-get install -y chromium (CI's .ci/run installs it)"
    from hamron_app.scene import Z_PATH
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from hamron.palette import OTHER_ROBOT, ROBOT

    app, base = doorway_server
    api = httpx.Client(base_url=base, timeout=10)
    viser_server, scene, sb = app.state.viser, app.state.scene, app.state.sandbox
    scene.set_overlays(lidar=False, fov1=False, predictions=False, attention=False, trails=False, goals=False, labels=False)
    st, pl = sb.state, sb.state.plans
    assert pl is not None and "paths" in scene.h
    # Points a third of the way along each leg, clear of every body (nothing drawn over them).
    bodies = np.concatenate([st.robot_pos[0], st.human_pos[0], st.obstacles[0, :, :2]])
    radii = np.concatenate([st.robot_radius[0], st.human_radius[0], st.obstacles[0, :, 2]])
    probes, colours = [], []
    for r in range(sb.sim.R):
        p = pl.path[0, r, : int(pl.count[0, r])]
        for a, b in zip(p[:-1], p[1:], strict=True):
            for f in (0.33, 0.66):
                q = a + f * (b - a)
                if (np.linalg.norm(bodies - q, axis=1) > radii + 0.4).all() and np.linalg.norm(q - st.robot_goal[0]).min() > 0.6:
                    probes.append(q)
                    colours.append(ROBOT if r == sb.selected else OTHER_ROBOT)
    assert len(probes) >= 3, "too few clear points on the paths"
    ARTIFACTS.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = launch_chromium(pw, profile, 1280, 800)
        try:
            page, pixels = open_and_project(ctx, api, viser_server, [(q[0], q[1], Z_PATH) for q in probes])

            def tinted(name: str) -> np.ndarray:
                """Whether the 5 x 5 pixels around each probe (the line is 3 px wide) hold one of
                the path's hue: saturated (the ground and the grid are grey) and tinted the way its
                colour is (the line comes out lighter than the palette's colour, not another hue)."""
                time.sleep(3.0)  # SwiftShader draws a changed scene within a second or two
                page.screenshot(path=str(ARTIFACTS / name))
                img = np.asarray(Image.open(ARTIFACTS / name).convert("RGB")).astype(float)
                out = []
                for (x, y), c in zip(pixels, colours, strict=True):
                    patch = img[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3)
                    tint = patch - patch.mean(1, keepdims=True)
                    want = np.asarray(c, float) - np.mean(c)
                    cos = tint @ want / (np.linalg.norm(tint, axis=1) * np.linalg.norm(want) + 1e-9)
                    out.append(bool(((patch.max(1) - patch.min(1) > 40) & (cos > 0.8)).any()))
                return np.array(out)

            shown = tinted("doorway_paths_shown.png")
            scene.h["paths"].visible = False
            hidden = tinted("doorway_paths_hidden.png")
        finally:
            ctx.close()
    assert shown.mean() >= 0.8, shown  # the path's colour is drawn where the path projects
    assert (~hidden).mean() >= 0.8, hidden  # ... by the path node: hidden, it is gone
