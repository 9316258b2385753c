"""A PettingZoo ``ParallelEnv`` over one environment of the simulator, for outside users.

Agents are ``robot_0 .. robot_{R-1}``. Observations are dicts ``{"lidar", "state", "nodes",
"mask"}`` (see ``hamron.sim.observation``); actions are (vx, vy) in the robot frame. By default a
robot that succeeds or collides is terminated and leaves the world ('remove' end mode); the
episode is truncated for everyone still running at max_steps. Needs the ``pettingzoo`` extra
(``pip install 'hamron[pettingzoo]'``); build one with :func:`parallel_env`.
"""

from __future__ import annotations

import functools
import os

import numpy as np
from pettingzoo import ParallelEnv

from hamron.sim.env import agent_spaces
from hamron.sim.observation import Observation
from hamron.sim.scenario import Scenario, load_scenario
from hamron.sim.simulator import Simulator
from hamron.sim.state import OUTCOME_NAMES


class HamronParallelEnv(ParallelEnv):
    metadata = {"name": "hamron_v0", "render_modes": []}

    def __init__(self, scenario: Scenario, end_mode: str = "remove", render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError("render_mode: hamron draws in the sandbox (hamron-viz), not in the env")
        sim_cfg = scenario.sim.model_copy(update={"end_mode": end_mode})
        self.scenario = scenario.model_copy(update={"sim": sim_cfg})
        self.sim = Simulator(self.scenario, 1)
        self.possible_agents = [f"robot_{i}" for i in range(self.sim.R)]
        self.agents: list[str] = []
        self.render_mode = None
        self._obs_space, self._act_space = agent_spaces(self.sim)
        self._rng = np.random.default_rng()
        self._state = None

    @functools.cache  # noqa: B019 - the spaces are fixed per env
    def observation_space(self, agent: str):
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str):
        return self._act_space

    def _agent_obs(self, obs: Observation, i: int) -> dict[str, np.ndarray]:
        return {
            "lidar": obs.lidar[0, i],
            "state": obs.state[0, i],
            "nodes": obs.nodes[0, i],
            "mask": obs.mask[0, i].astype(np.int8),
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state, obs = self.sim.reset(self._rng)
        self.agents = list(self.possible_agents)
        observations = {a: self._agent_obs(obs, i) for i, a in enumerate(self.agents)}
        return observations, {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        act = np.zeros((1, self.sim.R, 2))
        for a, v in actions.items():
            act[0, self.possible_agents.index(a)] = np.asarray(v, dtype=np.float64).reshape(2)
        self._state, out = self.sim.step(self._state, act, self._rng)
        obs = out.final_obs if out.env_done[0] else out.obs
        observations, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            i = self.possible_agents.index(a)
            observations[a] = self._agent_obs(obs, i)
            rewards[a] = float(out.reward[0, i])
            terms[a] = bool(out.terminated[0, i])
            truncs[a] = bool(out.truncated[0, i]) or (bool(out.env_done[0]) and not terms[a])
            infos[a] = {k: float(v[0, i]) for k, v in out.terms.items()}
            infos[a]["outcome"] = OUTCOME_NAMES[int(out.outcome[0, i])]
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return observations, rewards, terms, truncs, infos


def parallel_env(
    scenario: str | os.PathLike | Scenario = "paper_default", robots: int | None = None, **kwargs
) -> HamronParallelEnv:
    """PettingZoo's constructor convention: ``parallel_env()`` is the paper's setting;
    ``scenario`` is a scenario name, a JSON file or a :class:`Scenario`; ``robots`` overrides its
    robot count; other keywords go to :class:`HamronParallelEnv` (``end_mode``)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if robots is not None:
        sc = sc.with_robots(robots)
    return HamronParallelEnv(sc, **kwargs)
