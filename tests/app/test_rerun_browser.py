"""A recording opened through the ViewerHub renders in a real browser: Debian's chromium (headless,
SwiftShader) driven by Playwright loads the Rerun web viewer page the hub returns, the viewer
fetches the .rrd from the hub's file server and draws it with the file's blueprint.

The test fails (it does not skip) when chromium is missing. The screenshot is kept under
``test-artifacts/`` (git-ignored)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from hamron_app.shots import CHROMIUM, launch_chromium
from PIL import Image  # pillow: matplotlib's dependency, in the [test] extra through hamron[plot]

from hamron import palette
from hamron.recording.episodes import EpisodeRecorder
from hamron.recording.review import ViewerHub
from hamron.recording.world import WorldFrame
from hamron.sim.scenario import load_scenario
from hamron.sim.simulator import Simulator
from tests.helpers import private_xdg_dirs

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
RENDER_TIMEOUT_S = 60.0  # SwiftShader: the page draws its first frame in ~5-20 s here


def _sandbox_recording(path: Path) -> Path:
    sim = Simulator(load_scenario("paper_default"), 1)
    rng = np.random.default_rng(0)
    st, obs = sim.reset(rng)
    with EpisodeRecorder(path, "browser") as rec:
        for k in range(8):
            frame = WorldFrame.from_state(sim, st, 0, obs.lidar[0], nodes=obs.nodes[0], mask=obs.mask[0])
            rec.log_frame(0, k * sim.cfg.dt, frame, None if k == 0 else rng.normal(size=(sim.R, 4)))
            st, out = sim.step(st, rng.uniform(-1, 1, (1, sim.R, 2)), rng)
            obs = out.obs
    return path


def _pixels_near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> int:
    return int((np.abs(img[..., :3].astype(int) - np.asarray(rgb)).max(axis=-1) <= tol).sum())


def test_recording_opened_through_the_hub_renders(tmp_path, monkeypatch):
    from playwright.sync_api import sync_playwright

    assert CHROMIUM.exists(), f"{CHROMIUM} is missing: apt-get install -y chromium"
    private_xdg_dirs(tmp_path, monkeypatch)
    path = _sandbox_recording(tmp_path / "recordings" / "browser.rrd")
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "rerun_review.png"
    with ViewerHub() as hub, tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        url = hub.open(path)
        ctx = launch_chromium(pw, profile, 1200, 800)
        try:
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_selector("canvas", timeout=RENDER_TIMEOUT_S * 1000)
            deadline = time.monotonic() + RENDER_TIMEOUT_S
            robots = humans = 0
            while time.monotonic() < deadline:
                page.screenshot(path=str(shot))
                img = np.asarray(Image.open(shot).convert("RGB"))
                robots, humans = _pixels_near(img, palette.ROBOT), _pixels_near(img, palette.HUMAN)
                if robots > 200 and humans > 200:
                    break
                time.sleep(1.0)
        finally:
            ctx.close()
    _, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert counts.max() / counts.sum() < 0.98, f"the page is one flat colour ({shot})"
    # The recording itself is drawn (its robots and humans in the palette's colours), not an
    # error page or the welcome screen: the viewer fetched the file and opened its 2D view.
    assert robots > 200 and humans > 200, f"robot/human pixels: {robots}/{humans} ({shot})"
