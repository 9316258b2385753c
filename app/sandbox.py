"""The live world of the sandbox: one scenario, one environment, a policy per robot, playback.

Everything here is guarded by ``Sandbox.lock`` (re-entrant): the tick thread, viser's GUI and
click callbacks and the FastAPI handlers all call these methods, and each takes the lock for its
whole read-modify-publish. After every change the sandbox builds a :class:`WorldSnapshot`
(references to the new, never-mutated state arrays plus small copies) and hands it to its
listeners (the scene, the GUI) while still holding the lock, so a drawn frame is always one
consistent state.

Episodes run in evaluation's ``remove`` end mode: a robot that arrives or collides leaves the
world (other robots' sensors stop seeing it) and is drawn faded where it finished, with its
status. The episode ends when every robot is finished or at ``max_steps``; then playback pauses
on the final frame (or, with ``loop`` on, the next episode starts with the next seed). The
simulator runs with ``auto_reset=False`` so that the final frame can be shown.

Actions are computed one step ahead: right after a reset or a step, each policy acts on the
observation of the state now shown, so the attention edges drawn are the ones the policy used
for the state on screen, and "step" then applies those actions.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hamron.policy.base import Policy
from hamron.policy.hamron_net import HamronPolicy
from hamron.policy.registry import load_policy
from hamron.sim.detection import node_entity_table
from hamron.sim.observation import node_trajectory
from hamron.sim.scenario import Scenario
from hamron.sim.simulator import REWARD_TERMS, Simulator, StepOut
from hamron.sim.spawn import GenerationError
from hamron.sim.state import (
    COLLISION_HUMAN,
    COLLISION_OBSTACLE,
    COLLISION_ROBOT,
    COLLISION_WALL,
    OUTCOME_NAMES,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)

from . import editor
from .catalog import FALLBACK_POLICY, Catalog

RESEED_TRIES = 20  # seeds tried when a random draw fails
TRAIL_LENGTH = 16  # positions kept per body for the trails
COLLISIONS = (COLLISION_HUMAN, COLLISION_ROBOT, COLLISION_OBSTACLE, COLLISION_WALL)
STATUS_TEXT = {RUNNING: "running", SUCCESS: "arrived", TIMEOUT: "timeout"} | {
    c: "collided (" + OUTCOME_NAMES[c].removeprefix("collision_") + ")" for c in COLLISIONS
}


def sandbox_scenario(sc: Scenario) -> Scenario:
    """The scenario as the sandbox simulates it: evaluation's 'remove' end mode."""
    return sc.model_copy(update={"sim": sc.sim.model_copy(update={"end_mode": "remove"})})


@dataclass
class WorldSnapshot:
    """One frame of the live world, for drawing. Arrays are of the single environment (no E axis)."""

    layout: int  # changes when the world's layout (scenario, entity counts) changes
    scenario: Scenario
    t: int
    dt: float
    max_steps: int
    episode: int
    playing: bool
    episode_over: bool
    robot_pos: np.ndarray  # [R, 2]
    robot_yaw: np.ndarray  # [R]
    robot_goal: np.ndarray  # [R, 2]
    robot_radius: np.ndarray  # [R]
    robot_active: np.ndarray  # [R] bool
    status: np.ndarray  # [R] int8 outcome codes (RUNNING while in the world)
    human_pos: np.ndarray  # [H, 2]
    human_goal: np.ndarray  # [H, 2]
    human_radius: np.ndarray  # [H]
    obstacles: np.ndarray  # [O, 3]
    walls: np.ndarray  # [W, 4] (the 4 borders first)
    lidar: np.ndarray  # [R, rays] ranges (m)
    ray_angles: np.ndarray  # [rays] (rad, robot frame)
    lidar_range: float
    lidar_fov: float  # rad
    detection_fov: float  # rad
    detection_range: float
    trajectories: np.ndarray  # [R, N, horizon+1, 2] node trajectories, robot frame
    mask: np.ndarray  # [R, N] bool
    node_kind: np.ndarray  # [R, N] 0 ego, 1 robot, 2 human
    node_index: np.ndarray  # [R, N]
    learned: np.ndarray  # [R] bool: the robot's policy exposes attention and keep
    attention: np.ndarray  # [R, N] float (nan where not learned)
    keep: np.ndarray  # [R, N] float 0/1 (nan where not learned)
    robot_trail: np.ndarray  # [L, R, 2] oldest first
    human_trail: np.ndarray  # [L, H, 2]
    selected: int
    policies: list[str]


@dataclass
class Counters:
    episodes: int = 0  # finished episodes
    robot_episodes: int = 0
    successes: int = 0
    collisions: int = 0
    timeouts: int = 0
    steps: int = 0  # robot-steps of finished robot-episodes
    intrusions: int = 0


@dataclass
class Sandbox:
    """The live world. Construct, then call methods from any thread."""

    scenario: Scenario
    catalog: Catalog = field(default_factory=Catalog)
    policy: str | None = None  # the policy of every robot at start (None: the best shipped one)
    seed: int = 0

    def __post_init__(self) -> None:
        self.lock = threading.RLock()
        self.listeners: list[Callable[[WorldSnapshot], None]] = []
        self.message_listeners: list[Callable[[str, str], None]] = []
        self.layout = 0
        self.playing = False
        self.speed = 1.0  # x real time
        self.loop = False
        self.selected = 0
        self.counters = Counters()
        self.episode = 0
        self.tick_times: list[float] = []
        self.policies: dict[str, Policy] = {}
        self._policy_paths: dict[str, str] = {}
        spec = self.policy or self.best_policy()
        self.default_policy = FALLBACK_POLICY
        self.generation = editor.generation_of(self.scenario)
        self._install(self.scenario, keep_policies=False)
        try:
            self._set_policy_locked(None, spec)
        except (KeyError, ValueError) as e:
            self._message("warning", f"policy {spec!r} could not be used ({e}); running {FALLBACK_POLICY}")
        self._reset_locked(self.seed)

    # ----------------------------------------------------------------- listing
    def best_policy(self) -> str:
        return self.catalog.best_checkpoint() or FALLBACK_POLICY

    # ---------------------------------------------------------------- installing
    def _install(self, scenario: Scenario, keep_policies: bool = True) -> None:
        """Make ``scenario`` the live one (new simulator); robots beyond the old count get the
        default policy. Does not reset."""
        old_specs = getattr(self, "policy_specs", [])
        old_cfg = self.sim.cfg if hasattr(self, "sim") else None
        self.scenario = scenario
        self.sim = Simulator(sandbox_scenario(scenario), 1, auto_reset=False)
        fresh = old_cfg != self.sim.cfg  # policies hold the simulator settings: rebuild if they changed
        R = self.sim.R
        if keep_policies:
            self.policy_specs = [old_specs[i] if i < len(old_specs) else self.default_policy for i in range(R)]
        else:
            self.policy_specs = [FALLBACK_POLICY] * R
        # A learned policy must still fit the (maybe new) sensor settings.
        for spec in set(self.policy_specs):
            try:
                self._policy(spec, fresh=fresh)
            except (KeyError, ValueError) as e:
                self._message("warning", f"policy {spec} cannot run here ({e}); using {FALLBACK_POLICY}")
                self.policy_specs = [FALLBACK_POLICY if s == spec else s for s in self.policy_specs]
        self.selected = min(self.selected, R - 1)
        kind, index = node_entity_table(self.sim.R, self.sim.H)
        self.node_kind, self.node_index = kind, index
        self.layout += 1

    def _policy(self, spec: str, fresh: bool = False) -> Policy:
        name, target = self.catalog.resolve_policy(spec)
        if fresh or name not in self.policies:
            self.policies[name] = load_policy(target, self.sim.cfg)
        return self.policies[name]

    def _groups(self) -> dict[str, np.ndarray]:
        groups: dict[str, list[int]] = {}
        for i, s in enumerate(self.policy_specs):
            groups.setdefault(s, []).append(i)
        return {s: np.asarray(ix) for s, ix in groups.items()}

    # -------------------------------------------------------------------- policy
    def set_policy(self, robot: int | None, spec: str) -> str:
        """Give robot ``robot`` (None: every robot) the policy ``spec``; returns its name.
        Raises KeyError for an unknown policy, IndexError for a bad robot, ValueError when the
        checkpoint does not fit this scenario."""
        with self.lock:
            name = self._set_policy_locked(robot, spec)
            self._act_locked()
            self._publish()
            return name

    def _set_policy_locked(self, robot: int | None, spec: str) -> str:
        name, _ = self.catalog.resolve_policy(spec)
        if robot is not None and not 0 <= robot < self.sim.R:
            raise IndexError(f"robot {robot}: this scenario has robots 0..{self.sim.R - 1}")
        self._policy(name, fresh=name not in self.policies)  # load (and check) before assigning
        if robot is None:
            self.policy_specs = [name] * self.sim.R
            self.default_policy = name
        else:
            self.policy_specs[robot] = name
        for p in self.policies.values():  # assignments changed: recurrent state starts over
            p.reset()
        return name

    def _act_locked(self) -> None:
        """Compute the actions for the state now shown (one act per observation)."""
        R, N = self.sim.R, self.sim.N
        obs = self.obs.flat()
        actions = np.zeros((R, 2))
        self.attention = np.full((R, N), np.nan, dtype=np.float32)
        self.keep = np.full((R, N), np.nan, dtype=np.float32)
        self.learned = np.zeros(R, bool)
        for spec, idx in self._groups().items():
            pol = self._policy(spec)
            actions[idx] = pol.act(obs.index(idx))
            if isinstance(pol, HamronPolicy) and pol.last_keep is not None:
                self.attention[idx] = pol.last_attention
                self.keep[idx] = pol.last_keep
                self.learned[idx] = True
        self.actions = actions

    # ------------------------------------------------------------------ playback
    def play(self) -> None:
        with self.lock:
            if self.episode_over:
                self._next_episode_locked()
            self.playing = True
            self._publish()

    def pause(self) -> None:
        with self.lock:
            self.playing = False
            self._publish()

    def set_speed(self, speed: float) -> None:
        with self.lock:
            self.speed = float(np.clip(speed, 0.05, 100.0))

    def select(self, robot: int) -> None:
        with self.lock:
            if not 0 <= robot < self.sim.R:
                raise IndexError(f"robot {robot}: this scenario has robots 0..{self.sim.R - 1}")
            self.selected = int(robot)
            self._publish()

    def reset(self, seed: int | None = None) -> None:
        with self.lock:
            self._reset_locked(self.seed if seed is None else int(seed))
            self._publish()

    def _reset_locked(self, seed: int) -> None:
        # A crowded random scenario can fail to draw for some seeds: take the next ones.
        for k in range(RESEED_TRIES):
            try:
                rng = np.random.default_rng(seed + k)
                state, obs = self.sim.reset(rng)
                break
            except GenerationError as e:
                err = e
        else:
            raise editor.EditError(f"the scenario could not be drawn with seeds {seed}..{seed + RESEED_TRIES - 1}: {err}")
        if k:
            self._message("warning", f"seed {seed} gives no valid draw of this scenario; seed {seed + k} is used")
        self.seed, self.rng, self.state, self.obs = seed + k, rng, state, obs
        self.initial_state = self.state
        self.last_out: StepOut | None = None
        self.status = np.full(self.sim.R, RUNNING, np.int8)
        self.episode_over = False
        self.episode += 1
        self.robot_trail = [self.state.robot_pos[0].copy()]
        self.human_trail = [self.state.human_pos[0].copy()]
        self.terms = np.zeros((0, self.sim.R, len(REWARD_TERMS)))
        self.episode_counted = False
        for p in self.policies.values():
            p.reset()
        self._act_locked()

    def _next_episode_locked(self) -> None:
        seed = self.seed + 1 if not editor.is_fixed(self.scenario) else self.seed
        self._reset_locked(seed)

    def step(self, n: int = 1) -> int:
        """Advance ``n`` steps (fewer if the episode ends); returns the steps done."""
        with self.lock:
            done = 0
            for _ in range(n):
                if self.episode_over:
                    break
                self._step_locked()
                done += 1
            self._publish()
            return done

    def _step_locked(self) -> None:
        st, out = self.sim.step(self.state, self.actions[None], self.rng)
        self.state, self.obs, self.last_out = st, out.obs, out
        ended = out.outcome[0] != RUNNING
        self.status = np.where(ended & (self.status == RUNNING), out.outcome[0], self.status).astype(np.int8)
        c = self.counters
        for i in np.flatnonzero(ended):
            o = out.outcome[0, i]
            c.robot_episodes += 1
            c.successes += int(o == SUCCESS)
            c.collisions += int(o in COLLISIONS)
            c.timeouts += int(o == TIMEOUT)
            c.steps += int(out.ep_steps[0, i])
            c.intrusions += int(out.ep_intrusions[0, i])
        self.robot_trail = (self.robot_trail + [st.robot_pos[0].copy()])[-TRAIL_LENGTH:]
        self.human_trail = (self.human_trail + [st.human_pos[0].copy()])[-TRAIL_LENGTH:]
        terms = np.stack([out.terms[k][0] for k in REWARD_TERMS], -1)  # [R, 4]
        self.terms = np.concatenate([self.terms, terms[None]])[-self.sim.cfg.max_steps :]
        if out.env_done[0]:
            self.episode_over = True
            c.episodes += 1
        for spec, idx in self._groups().items():
            self._policy(spec).reset(out.reset_agents[0, idx])
        if self.episode_over:
            self.actions = np.zeros((self.sim.R, 2))
        else:
            self._act_locked()

    def tick(self) -> bool:
        """One tick of the playback loop (the tick thread calls it at ``speed / dt`` Hz)."""
        with self.lock:
            if not self.playing:
                return False
            if self.episode_over:
                if not self.loop:
                    self.playing = False
                    self._publish()
                    return False
                self._next_episode_locked()
            else:
                self._step_locked()
                if self.episode_over and not self.loop:
                    self.playing = False
            now = time.perf_counter()
            self.tick_times = (self.tick_times + [now])[-40:]
            self._publish()
            return True

    def tick_interval(self) -> float:
        return self.sim.cfg.dt / self.speed

    def tick_rate(self) -> float:
        """Measured ticks per second over the last ticks (0 when paused)."""
        ts = self.tick_times
        if len(ts) < 2 or time.perf_counter() - ts[-1] > 1.0:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    # ------------------------------------------------------------------- editing
    def edit(self, fn: Callable[[Scenario], Scenario]) -> Scenario:
        """Apply an editor operation to the (fixed) live scenario. On success the new scenario
        is swapped in and the episode restarts paused at its start; on :class:`EditError` nothing
        changes and the error propagates."""
        with self.lock:
            base = self.editable_scenario()
            new = fn(base)
            self._swap_locked(new)
            return new

    def editable_scenario(self) -> Scenario:
        """The live scenario with fixed entities (the current episode's draw, if it was random)."""
        with self.lock:
            if editor.is_fixed(self.scenario):
                return self.scenario
            return editor.to_fixed(self.scenario, self.initial_state)

    def begin_editing(self) -> None:
        """Turn a random scenario into its current draw (fixed entities), so edits apply to it."""
        with self.lock:
            if not editor.is_fixed(self.scenario):
                self._swap_locked(editor.to_fixed(self.scenario, self.initial_state))

    def randomise(self, seed: int | None = None) -> Scenario:
        """A new random draw from the generation parameters, as fixed entities."""
        with self.lock:
            seed = int(np.random.default_rng().integers(1 << 31)) if seed is None else seed
            gen = self.generation
            new = editor.to_fixed(gen, editor.draw(gen, seed))
            self._swap_locked(new)
            return new

    def load(self, scenario: Scenario) -> None:
        """Load another scenario (random parts stay random); the episode restarts paused."""
        with self.lock:
            old = self.generation
            self.generation = editor.generation_of(scenario)
            try:
                self._swap_locked(scenario)
            except Exception:
                self.generation = old
                raise

    def _swap_locked(self, scenario: Scenario) -> None:
        keys = ("scenario", "sim", "policy_specs", "layout", "node_kind", "node_index", "selected")
        old = {k: getattr(self, k) for k in keys}
        try:
            self._install(scenario)
            self._reset_locked(self.seed)
        except Exception:
            for k, v in old.items():
                setattr(self, k, v)
            raise
        self.playing = False
        self._publish()

    # ------------------------------------------------------------------ publishing
    def _message(self, level: str, text: str) -> None:
        for fn in list(self.message_listeners):
            fn(level, text)

    def snapshot(self) -> WorldSnapshot:
        with self.lock:
            st, sim = self.state, self.sim
            cfg = sim.cfg
            return WorldSnapshot(
                layout=self.layout, scenario=self.scenario, t=int(st.t[0]), dt=cfg.dt,
                max_steps=cfg.max_steps, episode=self.episode, playing=self.playing,
                episode_over=self.episode_over, robot_pos=st.robot_pos[0], robot_yaw=st.robot_yaw[0],
                robot_goal=st.robot_goal[0], robot_radius=st.robot_radius[0],
                robot_active=st.robot_active[0], status=self.status.copy(), human_pos=st.human_pos[0],
                human_goal=st.human_goal[0], human_radius=st.human_radius[0], obstacles=st.obstacles[0],
                walls=st.walls[0], lidar=self.obs.lidar[0], ray_angles=sim.ray_angles,
                lidar_range=cfg.lidar.max_range, lidar_fov=np.deg2rad(cfg.lidar.fov_deg),
                detection_fov=np.deg2rad(cfg.detection.fov_deg), detection_range=cfg.detection.max_range,
                trajectories=node_trajectory(self.obs.nodes[0]), mask=self.obs.mask[0],
                node_kind=self.node_kind, node_index=self.node_index, learned=self.learned.copy(),
                attention=self.attention.copy(), keep=self.keep.copy(),
                robot_trail=np.stack(self.robot_trail), human_trail=np.stack(self.human_trail),
                selected=self.selected, policies=list(self.policy_specs),
            )  # fmt: skip

    def _publish(self) -> None:
        if not self.listeners:
            return
        snap = self.snapshot()
        for fn in list(self.listeners):
            fn(snap)

    # ----------------------------------------------------------------- reporting
    def metrics(self) -> dict[str, Any]:
        """Live figures: this episode's robots, and totals over finished robot-episodes."""
        with self.lock:
            st = self.state
            s = self.status
            running = s == RUNNING
            steps = self.counters.steps + int(st.ep_steps[0][running].sum())
            intr = self.counters.intrusions + int(st.ep_intrusions[0][running].sum())
            ep_steps = int(st.ep_steps[0].sum())
            c = self.counters
            return {
                "t": int(st.t[0]),
                "time_s": float(st.t[0] * self.sim.cfg.dt),
                "max_steps": self.sim.cfg.max_steps,
                "episode": self.episode,
                "episode_over": self.episode_over,
                "running": int(running.sum()),
                "arrived": int((s == SUCCESS).sum()),
                "collided": int(np.isin(s, COLLISIONS).sum()),
                "timed_out": int((s == TIMEOUT).sum()),
                "episode_intrusion_ratio": float(st.ep_intrusions[0].sum() / ep_steps) if ep_steps else 0.0,
                "total": {
                    "episodes": c.episodes,
                    "robot_episodes": c.robot_episodes,
                    "successes": c.successes,
                    "collisions": c.collisions,
                    "timeouts": c.timeouts,
                    "intrusion_ratio": intr / steps if steps else 0.0,
                },
                "tick_rate": self.tick_rate(),
            }

    def state_json(self) -> dict[str, Any]:
        """The live world as JSON-ready data (``GET /api/state``)."""
        with self.lock:
            st, sc = self.state, self.scenario
            r = lambda a: np.round(np.asarray(a, dtype=float), 4).tolist()  # noqa: E731
            robots = []
            for i in range(self.sim.R):
                robots.append({
                    "index": i,
                    "position": r(st.robot_pos[0, i]),
                    "velocity": r(st.robot_vel[0, i]),
                    "yaw": round(float(st.robot_yaw[0, i]), 4),
                    "goal": r(st.robot_goal[0, i]),
                    "radius": float(st.robot_radius[0, i]),
                    "active": bool(st.robot_active[0, i]),
                    "status": STATUS_TEXT[int(self.status[i])],
                    "outcome": OUTCOME_NAMES[int(self.status[i])],
                    "policy": self.policy_specs[i],
                    "learned": bool(self.learned[i]),
                })  # fmt: skip
            humans = [
                {"index": h, "position": r(st.human_pos[0, h]), "velocity": r(st.human_vel[0, h]),
                 "goal": r(st.human_goal[0, h]), "radius": float(st.human_radius[0, h])}
                for h in range(self.sim.H)
            ]  # fmt: skip
            return {
                "scenario": sc.name,
                "fixed": editor.is_fixed(sc),
                "arena_size": sc.arena_size,
                "seed": self.seed,
                "playing": self.playing,
                "speed": self.speed,
                "loop": self.loop,
                "selected": self.selected,
                "layout": self.layout,
                "robots": robots,
                "humans": humans,
                "obstacles": [{"index": k, "position": r(o[:2]), "radius": round(float(o[2]), 4)} for k, o in enumerate(st.obstacles[0])],
                "walls": [{"index": k, "start": r(w[:2]), "end": r(w[2:]), "border": k < 4} for k, w in enumerate(st.walls[0])],
                "metrics": self.metrics(),
            }


__all__ = ["Sandbox", "WorldSnapshot", "sandbox_scenario"]
