"""Fixtures for the sandbox tests: a workspace in tmp_path (its scenarios/ and checkpoints/
folders), a tiny untrained HAMRON checkpoint, and the app under TestClient.

The shipped scenarios are always listed beside the workspace's; the shipped checkpoints are
hidden unless a test asks for them (``make_client(..., shipped_checkpoints=True)``), so that a
test's default policy is the fallback (ORCA) or its own tiny checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hamron import shipped
from hamron.ports import free_port
from hamron.sim.scenario import Scenario

SHIPPED = frozenset(shipped.scenario_names())


def small_scenario(name: str = "small", robots: int = 3, humans: int = 4) -> Scenario:
    """Fixed entities: robots on the left going right, humans in the middle, two obstacles."""
    return Scenario.model_validate(
        {
            "name": name,
            "obstacles": {"fixed": [{"x": 0.0, "y": 3.0, "radius": 0.5}, {"x": 2.0, "y": -3.5, "radius": 0.4}]},
            "humans": {
                "mode": "static",
                "fixed": [{"start": [-1.0 + 0.7 * k, -1.5 + 1.0 * k], "goal": [3.0, 4.5 - 1.2 * k]} for k in range(humans)],
            },
            "robots": {"fixed": [{"start": [-4.5, -3.0 + 2.5 * k], "goal": [4.5, 3.0 - 2.5 * k]} for k in range(robots)]},
        }
    )


def make_checkpoint(folder: Path, scenario: Scenario) -> Path:
    """A tiny untrained HAMRON checkpoint ``folder/policy.pt`` (keep logits near 0: a mixed mask)."""
    import torch

    from hamron.policy.checkpoint import save_checkpoint
    from hamron.policy.hamron_net import HamronNet, HamronNetConfig

    torch.manual_seed(0)
    cfg = HamronNetConfig.from_sim(
        scenario.sim, lidar_features=16, state_hidden=16, state_features=16, node_embed=8,
        keep_hidden=8, gru_hidden=16, head_hidden=16, keep_bias_init=0.0,
    )  # fmt: skip
    net = HamronNet(cfg)
    _calibrate_keep(net, scenario)
    path = folder / "policy.pt"
    save_checkpoint(path, {"net_config": cfg.model_dump(mode="json"), "scenario": scenario.model_dump(mode="json"), "train_config": {}, "model": net.state_dict()})
    return path


def _calibrate_keep(net, scenario: Scenario) -> None:
    """Shift the untrained keep logit so that about half of the visible edges are kept on the
    scenario's first observation (an untrained filter otherwise keeps all or drops all)."""
    import torch

    from hamron.sim.simulator import Simulator

    _, obs = Simulator(scenario, 1).reset(np.random.default_rng(0))
    o = obs.flat()
    t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt)  # noqa: E731
    with torch.no_grad():
        net.keep_out.weight.normal_(0.0, 1.0)
        seen = {}
        hook = net.keep_out.register_forward_hook(lambda m, i, out: seen.setdefault("logits", out))
        net(t(o.lidar), t(o.state), t(o.nodes), t(o.mask, torch.bool), net.initial_state(len(o.mask)), deterministic_mask=True)
        hook.remove()
        d = (seen["logits"][..., 0] - seen["logits"][..., 1])[:, 1:][t(o.mask, torch.bool)[:, 1:]]
        net.keep_out.bias[0] -= float(d.median())


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    """The sandbox's workspace folder (empty at first)."""
    d = tmp_path / "workspace"
    d.mkdir()
    return d


@pytest.fixture
def scenario_dir(workspace: Path) -> Path:
    """The workspace's scenarios/ folder, where the sandbox saves."""
    d = workspace / "scenarios"
    d.mkdir()
    return d


@pytest.fixture
def checkpoint_dir(workspace: Path) -> Path:
    """The workspace's checkpoints/ folder, holding one tiny untrained HAMRON checkpoint."""
    d = workspace / "checkpoints"
    make_checkpoint(d / "hamron_tiny", small_scenario())
    return d


@pytest.fixture
def make_client(workspace, scenario_dir, monkeypatch):
    """Build the app in-process over the test's workspace (lifespan on, viser on a free port,
    no tick thread)."""
    from fastapi.testclient import TestClient
    from hamron_app.server import create_app

    clients = []

    def make(scenario="paper_default", shipped_checkpoints=False, **kw):
        kw.setdefault("tick", False)
        if not shipped_checkpoints:
            monkeypatch.setattr(shipped, "checkpoint_names", lambda: ())
        app = create_app(scenario, viser_port=free_port(), workspace=workspace, **kw)
        c = TestClient(app)
        c.__enter__()
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.__exit__(None, None, None)


def free_spot(state: dict, radius: float, margin: float = 0.4) -> tuple[float, float]:
    """A grid point of the live world (``GET /api/state``) clear of every body and goal."""
    half = state["arena_size"] / 2
    bodies = [(o["position"], o["radius"]) for o in state["obstacles"]]
    bodies += [(h["position"], h["radius"]) for h in state["humans"]] + [(h["goal"], h["radius"]) for h in state["humans"]]
    bodies += [(r["position"], r["radius"]) for r in state["robots"]] + [(r["goal"], r["radius"]) for r in state["robots"]]
    for x in np.arange(-half + 1.0, half - 1.0, 0.25):
        for y in np.arange(-half + 1.0, half - 1.0, 0.25):
            if all(np.hypot(x - p[0], y - p[1]) > r + radius + margin for p, r in bodies):
                return round(float(x), 2), round(float(y), 2)
    raise AssertionError("no free spot")


def ray_to(x: float, y: float, height: float = 20.0):
    """A synthetic click event whose ray goes straight down onto ground point (x, y)."""

    class Event:
        ray_origin = (x, y, height)
        ray_direction = (0.0, 0.0, -1.0)
        client = None

    return Event()


__all__ = ["free_port", "free_spot", "small_scenario", "make_checkpoint", "ray_to"]
