"""Screenshots of the running sandbox in headless chromium (``hamron-viz screenshot``), e.g. the
README's ``docs/sandbox.png``. Needs Debian's chromium at ``/usr/bin/chromium`` and Playwright."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from hamron.ports import free_port

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


CONNECTED = "svg.tabler-icon-cloud-check"  # viser mounts its green cloud-check icon only once connected
CONNECT_TIMEOUT_MS = 90_000


def launch_chromium(pw, profile: str, width: int, height: int):
    """Debian's chromium, headless, under Playwright ``pw`` with the profile folder ``profile``."""
    return pw.chromium.launch_persistent_context(
        profile, executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS, viewport={"width": width, "height": height}
    )


def open_scene(ctx, viser_url: str, timeout_ms: int = CONNECT_TIMEOUT_MS):
    """A new page of ``ctx`` showing the viser scene at ``viser_url``, once it is connected."""
    page = ctx.new_page()
    page.goto(viser_url)
    page.wait_for_selector(CONNECTED, timeout=timeout_ms)
    return page


def screenshot(
    out: Path,
    scenario: str = "paper_default",
    policy: str | None = None,
    workspace: Path | None = None,
    steps: int = 14,
    seed: int = 0,
    width: int = 1400,
    height: int = 860,
    tab: str = "Run",
    settle_s: float = 4.0,
    all_robots: bool = False,
    waypoints: bool = False,
) -> Path:
    """Open the sandbox on ``scenario`` (robots on ``policy``; with ``waypoints``, Global
    waypoints on), play ``steps`` steps, and save what the browser shows to ``out``."""
    if not CHROMIUM.exists():
        raise FileNotFoundError(f"{CHROMIUM} is missing: apt-get install -y chromium")
    from fastapi.testclient import TestClient
    from playwright.sync_api import sync_playwright

    from .server import create_app

    app = create_app(scenario, policy=policy, seed=seed, viser_port=free_port(), workspace=workspace, tick=False)
    with TestClient(app) as api, tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = launch_chromium(pw, profile, width, height)
        try:
            page = open_scene(ctx, api.get("/api/info").json()["viser_url"])
            if waypoints:
                api.post("/api/sim/settings", json={"waypoints": True}).raise_for_status()
            state = api.post("/api/sim/step", json={"steps": steps}).json()
            running = [r["index"] for r in state["robots"] if r["active"]]
            if running:  # show the view of a robot still in the world
                api.post("/api/sim/settings", json={"selected": running[0]})
            if all_robots:
                app.state.scene.set_overlays(all_robots=True)
            if tab != "Run":
                page.get_by_role("tab", name=tab).click()
            time.sleep(settle_s)
            for button in page.locator(".mantine-Notification-closeButton").all():
                button.click()
            time.sleep(1.0)
            out = Path(out)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
        finally:
            ctx.close()
    return out


def training_screenshots(
    train_out: Path,
    review_out: Path,
    scenario: str = "paper_default",
    steps: int = 200_000,
    workspace: Path | None = None,
    width: int = 1400,
    height: int = 860,
) -> tuple[Path, Path]:
    """The README's pictures of training from the sandbox: start a run of ``steps`` from the
    Train tab on ``scenario``, shoot the tab once its curve has a few points (``train_out``),
    then open the run's recording in the Rerun web viewer (``review_out``). The run trains in a
    workspace of its own (a temporary one unless ``workspace``) and is stopped at the end."""
    if not CHROMIUM.exists():
        raise FileNotFoundError(f"{CHROMIUM} is missing: apt-get install -y chromium")
    from fastapi.testclient import TestClient
    from playwright.sync_api import sync_playwright

    from .server import create_app

    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        app = create_app(scenario, viser_port=free_port(), workspace=workspace or tmp)
        with TestClient(app) as api:
            panel, runs = app.state.gui.train, app.state.runs
            panel.steps.value = str(steps)
            st = panel.start()
            if st is None:
                raise RuntimeError("the Train tab refused the run (see the message above)")
            ctx = launch_chromium(pw, profile, width, height)
            try:
                page = open_scene(ctx, api.get("/api/info").json()["viser_url"])
                page.get_by_role("tab", name="Train").click()
                deadline = time.monotonic() + 30 * 60
                while time.monotonic() < deadline:  # until the run is done, or its curve has a third of its points
                    s = runs.status(st.name)
                    p = s.progress
                    if s.status != "running" or (p is not None and p.step >= steps / 3 and len(p.history) >= 8):
                        break
                    time.sleep(2.0)
                time.sleep(2.0)  # the tab refreshes about once a second
                for button in page.locator(".mantine-Notification-closeButton").all():
                    button.click()
                time.sleep(1.0)
                for out in (train_out, review_out):
                    Path(out).parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(train_out))
                if runs.status(st.name).status == "running":
                    runs.stop(st.name)  # it saves; the recording is folded into train.rrd
                runs.wait(st.name, timeout=120)
                url = api.post(f"/api/recordings/runs/{st.name}/train.rrd/open").json()["url"]
                review = ctx.new_page()
                review.goto(url)
                review.wait_for_selector("canvas", timeout=90_000)
                time.sleep(20.0)  # SwiftShader draws the viewer's first frames slowly
                review.screenshot(path=str(review_out))
            finally:
                ctx.close()
                if runs.status(st.name).status == "running":
                    runs.stop(st.name)
                    runs.wait(st.name, timeout=120)
    return Path(train_out), Path(review_out)
