"""Fixtures of the recording tests: a simulator world to draw, and no writes under the home folder."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from hamron.sim.scenario import load_scenario
from hamron.sim.simulator import Simulator
from tests.helpers import private_xdg_dirs


@pytest.fixture(autouse=True)
def _no_home_writes(tmp_path, monkeypatch):
    """Rerun's native binary writes analytics settings under XDG dirs: keep them in tmp."""
    private_xdg_dirs(tmp_path, monkeypatch)
    warnings.filterwarnings("ignore", message=".*no footer.*")


@pytest.fixture(scope="module")
def world():
    """paper_default (3 robots, 15 humans) after a few random steps: (sim, state, obs, step outputs)."""
    sim = Simulator(load_scenario("paper_default"), 1)
    rng = np.random.default_rng(0)
    st, obs = sim.reset(rng)
    outs = []
    for _ in range(3):  # a few steps, so that detections carry a velocity (predictions that move)
        st, out = sim.step(st, rng.uniform(-1, 1, (1, sim.R, 2)), rng)
        outs.append(out)
    return sim, st, outs[-1].obs, outs
