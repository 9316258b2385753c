"""Training across layouts: E environments drawn from a weighted mixture of scenarios.

A :class:`~hamron.sim.env.VectorEnv` simulates E copies of one scenario, with array shapes fixed
by it (robots R, humans H, obstacles, segments). :class:`MixedVectorEnv` holds one VectorEnv per
component with its share of the E environments (:func:`mixture_shares`), steps them all, and
concatenates their outputs along the environment axis in component order: environments
``0..n_0-1`` are component 0's, the next ``n_1`` component 1's, and so on. The API is
VectorEnv's (``reset``, ``step``, ``stagger``, ``state_dict``/``load_state_dict``).

Components differ in their node count N = R + H (the humans): observations are padded to the
largest N, the padded nodes all zeros and masked off (``mask`` False), which the networks ignore
(masked nodes are zeroed on entry and excluded from every softmax). Everything a shared policy
reads must agree: the robot count, and the settings of :data:`SHARED_SETTINGS`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hamron.sim.env import VectorEnv
from hamron.sim.observation import Observation
from hamron.sim.scenario import Scenario, ScenarioError, load_scenario

# SimConfig settings every component must share: what the policy network is built from (its
# input widths and scales: LiDAR, detection, time step, robot speed) and the global planner,
# which changes what the robots observe and how they are rewarded.
SHARED_SETTINGS = ("lidar", "detection", "planner", "dt", "robot.pref_speed")
_MIX_STREAM = 0x6D6978  # tells the components' seeds apart from the workers' (SeedSequence([seed, rank]))


def check_weights(weights: Mapping[str, float] | Sequence[float], field: str = "scenario_mix") -> None:
    """ValueError naming ``field`` unless every weight is finite and >= 0 and their sum is > 0."""
    items = list(weights.items()) if isinstance(weights, Mapping) else list(enumerate(weights))
    if not items:
        raise ValueError(f"{field}: give at least one scenario and its weight")
    for key, w in items:
        if not isinstance(w, int | float) or isinstance(w, bool) or not math.isfinite(w) or w < 0:
            raise ValueError(f"{field}: the weight of {key!r} must be a finite number >= 0, not {w!r}")
    total = sum(w for _, w in items)
    if not 0 < total < math.inf:
        raise ValueError(f"{field}: the weights must have a positive, finite sum, not {total!r}")


def mixture_shares(weights: Sequence[float], num_envs: int) -> list[int]:
    """How many of ``num_envs`` environments each component gets.

    Largest remainders (Hamilton's method) on the quotas ``num_envs * w / sum(w)``: each
    component first gets its quota rounded down, at least one if its weight is > 0 (none if it
    is 0); the environments left go one at a time to the largest remainder ``quota - share``
    (the earlier component on a tie). Where the minimum of one gave out more than there are,
    one at a time is taken back from the component furthest above its quota among those with
    more than one (the earlier on a tie). The shares sum to ``num_envs``."""
    check_weights(weights)
    w = np.asarray(weights, dtype=np.float64)
    positive = w > 0
    k = int(positive.sum())
    if num_envs < k:
        raise ValueError(f"scenario_mix: {k} scenarios with weight > 0 need at least {k} environments, not {num_envs}")
    quota = num_envs * w / w.sum()
    n = np.where(positive, np.maximum(1, np.floor(quota)), 0).astype(np.int64)
    while n.sum() < num_envs:
        # Rounded, so that equal weights tie exactly whatever the float error of the quotas.
        n[int(np.argmax(np.where(positive, np.round(quota - n, 9), -np.inf)))] += 1
    while n.sum() > num_envs:
        n[int(np.argmax(np.where(n > 1, np.round(n - quota, 9), -np.inf)))] -= 1
    return n.tolist()


def component_seed(seed: int | None, index: int) -> int | None:
    """The seed of component ``index``'s environments: component 0 keeps ``seed`` (a mixture of
    one scenario steps as a VectorEnv with that seed); the others draw theirs from it."""
    if seed is None or index == 0:
        return seed
    return int(np.random.SeedSequence([seed, _MIX_STREAM, index]).generate_state(1)[0])


def load_mixture(weights: Mapping[str, float], robots: int | None = None) -> dict[str, Scenario]:
    """The scenario of each name of ``weights`` (shipped, workspace or file, as
    :func:`~hamron.sim.scenario.load_scenario` finds them), with ``robots`` robots where given;
    ScenarioError naming ``scenario_mix`` and the name for one that cannot be loaded."""
    check_weights(weights)
    out: dict[str, Scenario] = {}
    for name in weights:
        try:
            sc = load_scenario(name)
        except ScenarioError as e:
            raise ScenarioError(f"scenario_mix: {e}") from e
        out[name] = sc if robots is None else sc.with_robots(robots)
    return out


def _setting(scenario: Scenario, path: str) -> Any:
    value: Any = scenario.sim
    for part in path.split("."):
        value = getattr(value, part)
    return value


def check_compatible(scenarios: Sequence[Scenario]) -> None:
    """ValueError naming the component and the setting unless one policy can act in all of
    ``scenarios``: the same number of robots, the same :data:`SHARED_SETTINGS`, distinct names."""
    first = scenarios[0]
    seen: set[str] = set()
    for sc in scenarios:
        if sc.name in seen:
            raise ValueError(f"scenario_mix: two components are named {sc.name!r}; each needs a name of its own")
        seen.add(sc.name)
        if sc.num_robots != first.num_robots:
            raise ValueError(
                f"scenario_mix: component {sc.name!r} has {sc.num_robots} robots, {first.name!r} has {first.num_robots};"
                " every component needs the same number (set robots)"
            )
        for path in SHARED_SETTINGS:
            if _setting(sc, path) != _setting(first, path):
                raise ValueError(
                    f"scenario_mix: component {sc.name!r} has sim.{path} = {_setting(sc, path)!r},"
                    f" {first.name!r} has {_setting(first, path)!r}; one policy needs them equal"
                    + (
                        " (training's waypoints setting turns the planner on in every component)"
                        if path == "planner"
                        else ""
                    )
                )


def main_component(weights: Sequence[float]) -> int:
    """The component a mixture is named by (the checkpoint's ``scenario``): the largest weight,
    the first on a tie."""
    return int(np.argmax(np.asarray(weights, dtype=np.float64)))


def pad_nodes(obs: Observation, n: int) -> Observation:
    """``obs`` with ``n`` nodes: the extra ones all zeros and masked off (a copy where padded)."""
    have = obs.nodes.shape[-2]
    if have == n:
        return obs
    nodes = np.zeros((*obs.nodes.shape[:-2], n, obs.nodes.shape[-1]), obs.nodes.dtype)
    nodes[..., :have, :] = obs.nodes
    mask = np.zeros((*obs.mask.shape[:-1], n), bool)
    mask[..., :have] = obs.mask
    return Observation(lidar=obs.lidar, state=obs.state, nodes=nodes, mask=mask, active=obs.active)


def concat_observations(parts: Sequence[Observation], n: int) -> Observation:
    """Observations of several environment batches, padded to ``n`` nodes, along axis 0."""
    padded = [pad_nodes(p, n) for p in parts]
    return Observation(
        **{
            name: np.concatenate([getattr(p, name) for p in padded])
            for name in ("lidar", "state", "nodes", "mask", "active")
        }
    )


class MixedVectorEnv:
    """``E`` environments split over several scenarios, stepped together.

    Args:
        scenarios: the components (same robot count and :data:`SHARED_SETTINGS`; names distinct).
        weights: one per component, finite and >= 0 with a positive sum; a component of weight 0
            gets no environment.
        num_envs: E, split by :func:`mixture_shares`.
        seed: component i's environments are seeded with ``component_seed(seed, i)``.
        end_mode: override every component's ``sim.end_mode``.
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        weights: Sequence[float],
        num_envs: int = 1,
        seed: int | None = 0,
        end_mode: str | None = None,
    ):
        if len(scenarios) != len(weights) or not scenarios:
            raise ValueError(
                f"scenario_mix: {len(scenarios)} scenarios and {len(weights)} weights; give one weight per scenario"
            )
        check_compatible(scenarios)
        self.shares = mixture_shares(weights, num_envs)
        used = [i for i, n in enumerate(self.shares) if n > 0]
        self.scenarios = [scenarios[i] for i in used]  # the components that have environments
        self.names = [sc.name for sc in self.scenarios]
        self.envs = [
            VectorEnv(scenarios[i], self.shares[i], seed=component_seed(seed, i), end_mode=end_mode) for i in used
        ]
        self.seed_index = used  # component i's seed is component_seed(seed, seed_index[i])
        counts = [env.num_envs for env in self.envs]
        bounds = np.concatenate([[0], np.cumsum(counts)])
        self.slices = [
            slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]  # each component's environments
        self.num_envs, self.num_robots = num_envs, self.envs[0].num_robots
        self.num_nodes = max(env.sim.N for env in self.envs)  # N of the observations (the largest component's)
        self.max_steps = np.concatenate(
            [np.full(n, env.config.max_steps, np.int64) for n, env in zip(counts, self.envs, strict=True)]
        )  # [E]
        self.component = np.concatenate(
            [np.full(n, k, np.int64) for k, n in enumerate(counts)]
        )  # [E] each environment's component

    def reset(self, seed: int | None = None) -> Observation:
        """Reset every environment (``seed``: reseed component i with ``component_seed(seed, i)``)."""
        parts = [
            env.reset(None if seed is None else component_seed(seed, i))
            for env, i in zip(self.envs, self.seed_index, strict=True)
        ]
        return concat_observations(parts, self.num_nodes)

    def stagger(self, rng: np.random.Generator) -> None:
        """:meth:`VectorEnv.stagger` for every component in turn, from the one ``rng``."""
        for env in self.envs:
            env.stagger(rng)

    def state_dict(self) -> dict[str, Any]:
        """Every component's :meth:`VectorEnv.state_dict`, with the components' names and
        environment counts (checked on load)."""
        return {
            "mixture": [
                {"name": name, "num_envs": env.num_envs} for name, env in zip(self.names, self.envs, strict=True)
            ],
            "components": [env.state_dict() for env in self.envs],
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`'s ``d`` (ValueError if ``d`` holds other components
        or other shares)."""
        if "components" not in d:
            raise ValueError("environment state: saved by one scenario's VectorEnv, not by a scenario mixture")
        mine = [{"name": name, "num_envs": env.num_envs} for name, env in zip(self.names, self.envs, strict=True)]
        saved = [{"name": c["name"], "num_envs": int(c["num_envs"])} for c in d["mixture"]]
        if saved != mine:
            raise ValueError(f"environment state: saved for the components {saved}, this mixture has {mine}")
        for env, part in zip(self.envs, d["components"], strict=True):
            env.load_state_dict(part)

    def step(self, actions: np.ndarray) -> tuple[Observation, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """actions [E, R, 2] (robot frame, m/s) -> obs, reward [E, R], terminated, truncated,
        info: as :meth:`VectorEnv.step`, every array concatenated in component order;
        ``info["final_obs"]`` holds the ``env_done`` environments' last observations in the
        order of ``np.flatnonzero(info["env_done"])``, padded as ``obs`` is."""
        act = np.asarray(actions)
        if act.shape != (self.num_envs, self.num_robots, 2):
            raise ValueError(f"action: expected shape {(self.num_envs, self.num_robots, 2)}, got {act.shape}")
        outs = [env.step(act[sl]) for env, sl in zip(self.envs, self.slices, strict=True)]
        obs = concat_observations([o[0] for o in outs], self.num_nodes)
        reward, terminated, truncated = (np.concatenate([o[k] for o in outs]) for k in (1, 2, 3))
        infos = [o[4] for o in outs]
        info: dict[str, Any] = {k: np.concatenate([i[k] for i in infos]) for k in infos[0] if k != "final_obs"}
        finals = [i["final_obs"] for i in infos if i["final_obs"] is not None]
        info["final_obs"] = concat_observations(finals, self.num_nodes) if finals else None
        return obs, reward, terminated, truncated, info
