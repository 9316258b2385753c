"""Evaluation harness: run a policy on a scenario for a number of episodes, collect metrics.

Evaluation uses the 'remove' end mode (a finished robot leaves the world; an episode ends when
every robot is done or at max_steps). Episodes run in batches of environments; batch b is seeded
with ``seed + b``, so a (scenario, policy, episodes, seed) tuple always gives the same figures.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hamron.policy.base import Policy, scenario_for
from hamron.sim.env import VectorEnv
from hamron.sim.metrics import EpisodeLog
from hamron.sim.scenario import Scenario
from hamron.sim.state import State

MAX_BATCH = 100


# (the state before a step and after it, the actions [n, R, 2], the step's info, which
# environments were still running [n]): called after every step, for analyses beyond the log
StepWatcher = Callable[[State, State, np.ndarray, dict, np.ndarray], None]


def evaluate(
    policy: Policy, scenario: Scenario, episodes: int, seed: int = 0, batch: int = MAX_BATCH, watch: StepWatcher | None = None
) -> EpisodeLog:
    """Run ``episodes`` episodes; returns the log of every robot-episode. A policy trained with
    the global planner runs with it (``scenario_for``). ``watch``, if given, sees every step."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    scenario = scenario_for(policy, scenario)
    log = EpisodeLog(dt=scenario.sim.dt)
    done_total, b = 0, 0
    while done_total < episodes:
        n = min(batch, episodes - done_total)
        env = VectorEnv(scenario, num_envs=n, seed=seed + b, end_mode="remove")
        obs = env.reset()
        policy.reset()
        finished = np.zeros(n, bool)
        while not finished.all():
            actions = policy.act(obs.flat()).reshape(n, env.num_robots, 2)
            before = env.state if watch is not None else None
            obs, _, _, _, info = env.step(actions)
            if watch is not None:
                watch(before, env.state, actions, info, ~finished)
            log.add_info(info, where=~finished[:, None])
            finished |= info["env_done"]
            policy.reset(info["reset_agents"].reshape(-1))
        done_total += n
        b += 1
    return log
