"""Every shipped checkpoint (``checkpoints/NAME/policy.pt``, package data) runs live in the sandbox on the
default scenario, with its Gumbel-attention edges drawn as its keep mask says."""

from __future__ import annotations

import numpy as np
import pytest

from hamron import shipped

SHIPPED_CHECKPOINTS = sorted(shipped.checkpoint_names())


def test_a_hamron_checkpoint_is_shipped():
    # The sandbox's default policy; without it the parametrised test below would run nothing.
    assert any(name.startswith("hamron") for name in SHIPPED_CHECKPOINTS)


@pytest.mark.parametrize("name", SHIPPED_CHECKPOINTS)
def test_shipped_checkpoint_runs_live_with_its_attention_edges(make_client, name):
    c = make_client("paper_default", policy=name, shipped_checkpoints=True)
    sb, scene = c.app.state.sandbox, c.app.state.scene
    assert {r["policy"] for r in c.get("/api/state").json()["robots"]} == {name}
    scene.set_overlays(all_robots=True)
    c.post("/api/sim/step", json={"steps": 5})
    pol = sb.policies[name]
    R, N = sb.sim.R, sb.sim.N
    mask = sb.obs.mask[0]
    kept = (pol.last_keep[:, 1:] > 0.5) & mask[:, 1:] & sb.state.robot_active[0][:, None]
    opac = scene.h["edges"].batched_opacities.reshape(R, N - 1)
    np.testing.assert_array_equal(opac == 1.0, kept)
    s = c.get("/api/state").json()
    assert s["metrics"]["t"] == 5 or s["metrics"]["episode_over"]


@pytest.mark.parametrize("name", SHIPPED_CHECKPOINTS)
def test_shipped_checkpoint_is_in_the_safe_format(name):
    import torch

    from hamron.policy.checkpoint import FORMAT_VERSION, checkpoint_problem

    path = shipped.checkpoint_dir() / name / "policy.pt"
    data = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain data only
    assert data["format_version"] == FORMAT_VERSION and data["kind"] == "hamron"
    assert checkpoint_problem(path) is None
