"""Small builders shared by the tests."""

from __future__ import annotations

from hamron.sim.config import SimConfig
from hamron.sim.scenario import Scenario


def make_scenario(robots, humans=(), obstacles=(), walls=(), arena_size=12.0, human_mode="static", random_humans=0, **sim) -> Scenario:
    """A scenario with fixed entities: robots/humans as ((x, y), (gx, gy)), obstacles as (x, y, r),
    walls as (x1, y1, x2, y2); ``sim`` overrides SimConfig fields (nested ones as dicts)."""
    cfg = SimConfig.model_validate(sim)
    return Scenario.model_validate(
        {
            "name": "test",
            "arena_size": arena_size,
            "walls": [{"start": w[:2], "end": w[2:]} for w in walls],
            "obstacles": {"fixed": [{"x": o[0], "y": o[1], "radius": o[2]} for o in obstacles]},
            "humans": {"mode": human_mode, "count": random_humans, "fixed": [{"start": s, "goal": g} for s, g in humans]},
            "robots": {"fixed": [{"start": s, "goal": g} for s, g in robots]},
            "sim": cfg.model_dump(),
        }
    )


def private_xdg_dirs(tmp_path, monkeypatch) -> None:
    """Point the XDG config/data/cache folders into ``tmp_path``: what Rerun writes there
    (analytics settings) stays out of the home folder."""
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / "xdg" / var.lower()))


def save_network_checkpoint(folder, arch: str, scenario: Scenario, seed: int = 0, adjust=None):
    """An untrained ``arch`` checkpoint ``folder/policy.pt`` for ``scenario`` (``adjust(net)``
    may change its weights first); returns the network."""
    import torch

    from hamron.policy.checkpoint import POLICY_FILE, save_checkpoint
    from hamron.policy.networks import build_network, network_config

    torch.manual_seed(seed)
    cfg = network_config(arch, scenario.sim)
    net = build_network(cfg)
    if adjust is not None:
        with torch.no_grad():
            adjust(net)
    payload = {
        "arch": arch, "net_config": cfg.model_dump(mode="json"), "scenario": scenario.model_dump(mode="json"),
        "train_config": {"arch": arch, "seed": seed}, "model": net.state_dict(),
    }  # fmt: skip
    save_checkpoint(folder / POLICY_FILE, payload)
    return net
