"""hamron: multi-robot social navigation (simulator, HAMRON policy, training, sandbox).

The names a user needs come from the top::

    from hamron import VectorEnv, load_scenario, load_policy, Simulator

    scenario = load_scenario("paper_default").with_robots(3)
    env = VectorEnv(scenario, num_envs=16, seed=0)
    policy = load_policy("hamron_paper_default_3r", scenario.sim)

and ``hamron.parallel_env("paper_default", robots=3)`` builds a PettingZoo ``ParallelEnv``.
They are imported on first use, so ``import hamron`` stays cheap (no numba or torch).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it
_EXPORTS = {
    "Scenario": "hamron.sim.scenario",
    "ScenarioError": "hamron.sim.scenario",
    "load_scenario": "hamron.sim.scenario",
    "Simulator": "hamron.sim.simulator",
    "VectorEnv": "hamron.sim.env",
    "Observation": "hamron.sim.observation",
    "Policy": "hamron.policy.base",
    "load_policy": "hamron.policy.registry",
    "parallel_env": "hamron.sim.pettingzoo_env",
    "Workspace": "hamron.workspace",
}
__all__ = [  # the same names as _EXPORTS (tests/test_public_api.py checks)
    "Observation", "Policy", "Scenario", "ScenarioError", "Simulator", "VectorEnv", "Workspace",
    "load_policy", "load_scenario", "parallel_env", "__version__",
]  # fmt: skip

if TYPE_CHECKING:
    from hamron.policy.base import Policy
    from hamron.policy.registry import load_policy
    from hamron.sim.env import VectorEnv
    from hamron.sim.observation import Observation
    from hamron.sim.pettingzoo_env import parallel_env
    from hamron.sim.scenario import Scenario, ScenarioError, load_scenario
    from hamron.sim.simulator import Simulator
    from hamron.workspace import Workspace


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hamron' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
