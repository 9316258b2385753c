"""The one policy interface every controller implements: observation batch -> action batch.

Learned (HAMRON, checkpoints) and non-learned (straight-to-goal, social force, ORCA) policies
all take a flat :class:`~hamron.sim.observation.Observation` with batch shape ``[B]`` and return
actions ``[B, 2]``: (vx, vy) in each robot's own frame (m/s). A recurrent policy keeps one hidden
state per agent slot; the caller clears it with :meth:`Policy.reset` where an agent was reset.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Literal

import numpy as np

from hamron.sim.config import PlannerConfig, SimConfig
from hamron.sim.observation import Observation

# The architectures of learned policies (built by hamron.policy.networks; named here, without
# torch, for the training config).
Arch = Literal["hamron", "lidar_nav", "height"]


class Policy(ABC):
    """Maps a batch of observations to a batch of robot-frame velocity commands."""

    name: str = "policy"
    # The global planner a policy was trained with (``SimConfig.planner``), which it needs
    # wherever it runs: its observed goal is the waypoint. None: it steers at the goal itself.
    planner: PlannerConfig | None = None

    def __init__(self, sim: SimConfig):
        self.sim = sim

    def reset(self, done: np.ndarray | None = None) -> None:  # noqa: B027 - a no-op default
        """Forget recurrent state for every agent (``done is None``) or where ``done [B]`` is True.

        Stateless policies need not override this.
        """

    @abstractmethod
    def act(self, obs: Observation) -> np.ndarray:
        """Return actions ``[B, 2]`` (robot frame, m/s) for a flat observation batch ``[B]``."""


def scenario_for(policy: Policy, scenario):
    """``scenario`` as ``policy`` must see it: with the planner the policy was trained with
    turned on, whatever the scenario file says (a :class:`~hamron.sim.scenario.Scenario`)."""
    return scenario if policy.planner is None else scenario.with_planner(policy.planner)
