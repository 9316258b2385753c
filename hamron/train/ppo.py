"""Independent PPO with one shared recurrent policy (IPPO, parameter sharing).

Every robot of every environment is one sample of the batch: the flat agent axis is
B = E x R. Each robot's critic sees only its own observation; rewards are its own. A rollout's
buffers are ``[T, B, ...]``; the GRU state is carried across steps and zeroed
where an agent was reset; for the update the rollout is cut into chunks of ``chunk_len`` steps,
each starting from the hidden state the rollout had there.

Truncated robot-episodes (still running at max_steps) bootstrap from the value of their final
observation, added to the last reward (gamma * V(final)); terminated ones (success, collision)
do not bootstrap.

The Gumbel noise of the interaction filter drawn during the rollout is stored and reused by the
update, so every action is re-evaluated under the very sparse graph that produced it.
"""

from __future__ import annotations

import contextlib
import functools
import math
import signal
import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

import numba
import numpy as np
import torch
from pydantic import BaseModel
from tqdm import tqdm

from hamron.files import remove_stale_temporaries
from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, check_compatible, read_checkpoint, save_checkpoint
from hamron.policy.hamron_net import sample_gumbel
from hamron.policy.learned import LearnedPolicy
from hamron.policy.networks import DEFAULT_ARCH, architecture_of, build_network, network_config, parse_network_config
from hamron.policy.registry import checkpoint_path
from hamron.sim.env import VectorEnv
from hamron.sim.metrics import EpisodeLog
from hamron.sim.mixture import MixedVectorEnv, load_mixture, main_component
from hamron.sim.observation import STATE_DIM, Observation, S
from hamron.sim.scenario import Scenario, load_scenario
from hamron.sim.simulator import REWARD_TERMS
from hamron.sim.state import TIMEOUT
from hamron.train.config import TrainConfig, resume_config
from hamron.train.overlap import RolloutProcess
from hamron.train.progress import PROGRESS_FILE, ProgressWriter, Status
from hamron.train.rollout import Buffers, Rollout, RolloutShape, minibatches, sequences, zeros_on
from hamron.train.workers import Collective, WorkerGroup, merge_stats, trainer_setup, weights_digest, worker_seed

SNAPSHOT_FOLDER = "snapshots"  # policy exports kept every snapshot_every updates (time to target)


def use_threads(n: int) -> None:
    """Give the simulator's kernels and torch ``n`` threads each (process-wide). They share the
    cores: oversubscribed OpenMP threads spin against each other (docs/design.md), so numba gets
    the same budget. Numba first: launching its OpenMP layer resets the process-wide OpenMP
    thread count, which would undo torch's setting when torch's pool already exists."""
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(n)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 matrix products in hardware: a CUDA device that
    supports bfloat16, or a CPU with AMX tiles or AVX512-BF16. Elsewhere oneDNN emulates them,
    and a bfloat16 update ran 8.5x slower than float32 on an AVX2-only CPU (docs/training.md,
    Speed). torch exposes the CPU's features only as private helpers; without them, say no."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    probes = (getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))
    return any(probe is not None and probe() for probe in probes)


def resolve_precision(name: str, device: torch.device) -> str:
    """``TrainConfig.precision`` as the update runs it: ``auto`` -> bfloat16 where the device
    has it natively, float32 elsewhere; the other values as they are."""
    if name == "auto":
        return "bfloat16" if native_bfloat16(device) else "float32"
    return name


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, next_value: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over ``[T, B]``.

    ``dones[t]``: the agent's episode ended at step t (its next observation starts a new one).
    Returns (advantages, returns) ``[T, B]``.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nxt = next_value if t == T - 1 else values[t + 1]
        nonterminal = 1.0 - dones[t]
        delta = rewards[t] + gamma * nxt * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


def masked_mean(x: torch.Tensor, w: torch.Tensor, wsum: torch.Tensor) -> torch.Tensor:
    """Mean of x over the samples with weight w (agents in the world)."""
    return (x * w).sum() / wsum


def kl_terms(logratio: torch.Tensor) -> torch.Tensor:
    """Per-sample terms ``(r - 1) - log r`` of the approximate KL, ``r = exp(logratio)``: their
    mean over samples of one policy estimates its KL divergence from the other's."""
    return (logratio.exp() - 1) - logratio


def ppo_loss(
    new_logp: torch.Tensor,
    old_logp: torch.Tensor,
    advantages: torch.Tensor,
    new_values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    weights: torch.Tensor,
    *,
    clip_coef: float,
    vf_coef: float,
    ent_coef: float,
    norm_adv: bool = True,
    clip_vloss: bool = False,
    prox_logp: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The clipped PPO objective of one minibatch, every term a ``weights``-weighted mean.

    All inputs have one shape (the samples, e.g. ``[L, n]``): the log-probabilities of the taken
    actions under the current and the rollout's policy, the rollout's advantages, the current
    and the rollout's values, the returns, the current policy's entropy, and the sample weights
    (1 for an agent in the world, 0 for padding). ``norm_adv`` standardises the advantages
    (weighted); ``clip_vloss`` clips the new value to within ``clip_coef`` of the rollout's.

    Returns ``(loss, stats)``: ``loss = policy_loss - ent_coef * entropy + vf_coef *
    value_loss``, and the detached scalars ``policy_loss``, ``value_loss``, ``entropy``,
    ``approx_kl`` (the ``(r - 1) - log r`` estimator) and ``clipfrac`` (share of samples whose
    ratio left ``[1 - clip_coef, 1 + clip_coef]``).

    ``prox_logp``: the log-probabilities under a *proximal* policy, for rollouts collected by an
    older one (the decoupled objective of Hilton et al., 2021, "Batch size-invariance for policy
    optimization"): the ratio, its clipping and ``approx_kl`` are then taken against the
    proximal policy, and each sample's term is weighted by proximal / rollout probability, so
    that the step is bounded around the proximal policy rather than pulled back to the old one.
    With ``prox_logp == old_logp`` it is the plain objective.
    """
    wmean = functools.partial(masked_mean, w=weights, wsum=weights.sum().clamp_min(1.0))
    logratio = new_logp - (old_logp if prox_logp is None else prox_logp)
    ratio = logratio.exp()
    a = advantages
    if norm_adv:
        mu = wmean(a)
        sd = torch.sqrt(wmean((a - mu) ** 2)).clamp_min(1e-8)
        a = (a - mu) / sd
    pg = torch.max(-a * ratio, -a * ratio.clamp(1 - clip_coef, 1 + clip_coef))
    pg_loss = wmean(pg if prox_logp is None else (prox_logp - old_logp).exp() * pg)
    if clip_vloss:
        v_clip = old_values + (new_values - old_values).clamp(-clip_coef, clip_coef)
        v_loss = 0.5 * wmean(torch.max((new_values - returns) ** 2, (v_clip - returns) ** 2))
    else:
        v_loss = 0.5 * wmean((new_values - returns) ** 2)
    ent = wmean(entropy)
    loss = pg_loss - ent_coef * ent + vf_coef * v_loss
    with torch.no_grad():
        stats = {
            "policy_loss": pg_loss.detach(),
            "value_loss": v_loss.detach(),
            "entropy": ent.detach(),
            "approx_kl": wmean(kl_terms(logratio)),
            "clipfrac": wmean(((ratio - 1).abs() > clip_coef).float()),
        }
    return loss, stats


LossFn = Callable[[torch.nn.Module, dict[str, torch.Tensor], torch.Tensor], tuple[torch.Tensor, dict[str, torch.Tensor]]]
LogProbFn = Callable[[torch.nn.Module, dict[str, torch.Tensor], torch.Tensor], torch.Tensor]


def evaluate_actions(
    net: torch.nn.Module, d: dict[str, torch.Tensor], h0: torch.Tensor, bf16: bool, device_type: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The network over a minibatch's GRU sequences (``d``: the rollout's buffers, each ``[L,
    n, ...]``; ``h0 [n, H]``), under bfloat16 autocast where ``bf16``: the log-probabilities of
    the taken actions, the policy's entropy and the values, float32, ``[L, n]`` each."""
    with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
        out = net.forward_sequence(
            d["lidar"], d["state"], d["nodes"], d["mask"], h0, d["starts"], deterministic_mask=False, gumbel_noise=d["noise"]
        )
    mean, log_std, value = out.mean.float(), out.log_std.float(), out.value.float()
    dist = torch.distributions.Normal(mean, log_std.exp())
    return dist.log_prob(d["actions"]).sum(-1), dist.entropy().sum(-1), value


def make_minibatch_loss(cfg: TrainConfig, device: torch.device) -> LossFn:
    """The update's loss of one minibatch, ``loss_fn(net, d, h0) -> (loss, stats)``:
    :func:`evaluate_actions` under the configured autocast (:func:`resolve_precision` on
    ``device``; ``d`` also holds the advantages ``adv`` and returns ``ret``, and with overlap the
    proximal policy's log-probabilities ``prox``), then :func:`ppo_loss`. The settings are bound
    as Python constants, so that ``torch.compile`` can trace the whole function into one graph
    (forward and backward)."""
    bf16 = resolve_precision(cfg.precision, device) == "bfloat16"
    device_type = device.type
    coefs = dict(
        clip_coef=cfg.clip_coef, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, norm_adv=cfg.norm_adv, clip_vloss=cfg.clip_vloss
    )

    def loss_fn(net: torch.nn.Module, d: dict[str, torch.Tensor], h0: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        logp, entropy, value = evaluate_actions(net, d, h0, bf16, device_type)
        return ppo_loss(
            logp, d["logprobs"], d["adv"], value, d["values"], d["ret"], entropy, d["valid"], prox_logp=d.get("prox"), **coefs
        )

    return loss_fn


def make_log_probs(cfg: TrainConfig, device: torch.device) -> LogProbFn:
    """``log_probs(net, d, h0)``: the log-probabilities of a minibatch's actions as the update's
    forward pass computes them (the same autocast), without gradients; compiled with
    ``cfg.compile`` inference (what the rollout process runs it with, for the proximal policy)."""
    bf16 = resolve_precision(cfg.precision, device) == "bfloat16"
    device_type = device.type

    @torch.no_grad()
    def log_probs(net: torch.nn.Module, d: dict[str, torch.Tensor], h0: torch.Tensor) -> torch.Tensor:
        return evaluate_actions(net, d, h0, bf16, device_type)[0]

    return torch.compile(log_probs, dynamic=False) if cfg.compile in ("inference", "both") else log_probs


def clip_to_speed(action: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Clip (vx, vy) to norm <= the robot's preferred speed (state column pref_speed)."""
    vmax = state[..., S["pref_speed"]]
    norm = action.norm(dim=-1).clamp_min(1e-12)
    return action * torch.clamp(vmax / norm, max=1.0).unsqueeze(-1)


def obs_tensors(obs: Observation, device) -> tuple[torch.Tensor, ...]:
    f = obs.flat()
    return (
        torch.as_tensor(f.lidar, device=device),
        torch.as_tensor(f.state, device=device),
        torch.as_tensor(f.nodes, device=device),
        torch.as_tensor(f.mask, device=device),
        torch.as_tensor(f.active, device=device),
    )


class Trainer:
    """Owns the environments, the network, the optimiser and the run folder."""

    def __init__(
        self,
        cfg: TrainConfig,
        run_dir: Path,
        scenario: Scenario | None = None,
        net_config: BaseModel | None = None,
        recorder=None,
        rank: int = 0,
        resume: bool = False,
        mix_scenarios: dict[str, Scenario] | None = None,
    ):
        """``scenario``: the scenario to train on (default: ``cfg.scenario``'s, with ``cfg.robots``
        robots); ``mix_scenarios``: with ``cfg.scenario_mix``, the scenario of each of its names
        (default: loaded by name, with ``cfg.robots`` robots). ``cfg.waypoints`` (the planner) and
        ``cfg.collision_reward`` apply to all of them (``training_scenario``).

        ``rank``: this process's place among ``cfg.workers`` data-parallel processes (rank 0, the
        default, starts the others and alone writes the run folder; :mod:`hamron.train.workers`);
        ``resume``: the workers continue from the run's checkpoint too (:meth:`from_checkpoint`).

        ``cfg.compile`` runs the rollout's per-step forward pass (``inference``), the update's
        loss, forward and backward (``update``), or both through ``torch.compile`` (inductor); off
        by default: it changes the results in the last bits (float32 inference: about 3e-7) and
        costs compile time at the start (docs/training.md, "Speed")."""
        self.created_at = time.perf_counter()
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        use_threads(cfg.threads)
        self.device = resolve_device(cfg.device)
        # With a mixture, the components (name -> scenario, weights from cfg.scenario_mix); the
        # run's scenario is then its main component (the largest weight), the checkpoint's.
        self.mix_scenarios: dict[str, Scenario] | None = None
        if cfg.scenario_mix is not None:
            if scenario is not None:
                raise ValueError("scenario: a scenario_mix run takes its scenarios from mix_scenarios, not scenario")
            if mix_scenarios is None:
                mix_scenarios = load_mixture(cfg.scenario_mix, robots=cfg.robots)
            if list(mix_scenarios) != list(cfg.scenario_mix):
                raise ValueError(f"mix_scenarios: names {list(mix_scenarios)} differ from scenario_mix's {list(cfg.scenario_mix)}")
            self.mix_scenarios = {name: training_scenario(sc, cfg) for name, sc in mix_scenarios.items()}
            self.scenario = list(self.mix_scenarios.values())[main_component(list(cfg.scenario_mix.values()))]
        else:
            if scenario is None:
                scenario = load_scenario(cfg.scenario)
                if cfg.robots is not None:
                    scenario = scenario.with_robots(cfg.robots)
            self.scenario = training_scenario(scenario, cfg)
        self.rank, self.world = rank, cfg.workers
        seed = worker_seed(cfg.seed, rank)
        # This process's share of the environments (E, B: local; batch_steps: all processes').
        local_envs = cfg.num_envs // cfg.workers
        if self.mix_scenarios is not None:
            self.env = MixedVectorEnv(
                list(self.mix_scenarios.values()), list(cfg.scenario_mix.values()), num_envs=local_envs, seed=seed, end_mode="respawn"
            )
            self.max_steps = self.env.max_steps  # [E]: the components' episode lengths may differ
        else:
            self.env = VectorEnv(self.scenario, num_envs=local_envs, seed=seed, end_mode="respawn")
            self.max_steps = np.full(local_envs, self.scenario.sim.max_steps)
        self.E, self.R = self.env.num_envs, self.env.num_robots
        self.B = self.E * self.R
        if cfg.rollout_steps % cfg.chunk_len:
            raise ValueError("chunk_len must divide rollout_steps")
        torch.manual_seed(cfg.seed)
        initial = None if (resume or cfg.init_from is None) else read_checkpoint(checkpoint_path(cfg.init_from))
        if initial is not None and net_config is None:
            net_config = parse_network_config(initial.get("arch", DEFAULT_ARCH), initial["net_config"])
            check_compatible(net_config, self.scenario.sim, cfg.init_from)
        self.net_config = net_config or network_config(cfg.arch, self.scenario.sim)
        if architecture_of(self.net_config) != cfg.arch:
            where = f"the checkpoint {cfg.init_from!r} holds" if initial is not None else "the network config given is"
            raise ValueError(f"arch: the run trains {cfg.arch!r}, {where} {architecture_of(self.net_config)!r}'s")
        self.net = build_network(self.net_config).to(self.device)
        self.precision = resolve_precision(cfg.precision, self.device)  # the update's autocast dtype
        if initial is not None:  # TrainConfig.init_from: fine-tune its weights
            self.net.load_state_dict(initial["model"])
        # Fused: one kernel per step instead of about ten per parameter (0.5 against 2.4 ms a step
        # here). A checkpoint's optimizer state keeps its own setting: a run saved unfused resumes unfused.
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True)
        loss_fn = make_minibatch_loss(cfg, self.device)
        self._loss_fn = torch.compile(loss_fn, dynamic=False) if cfg.compile in ("update", "both") else loss_fn
        # Only the rollout's per-step call, whose batch is always B agents: the bootstrap calls
        # have other shapes and would recompile.
        self._act = torch.compile(self.net, dynamic=False) if cfg.compile in ("inference", "both") else self.net
        self.sample_gen = torch.Generator().manual_seed(seed + 1)  # actions and Gumbel noise
        self.shuffle_rng = np.random.default_rng(seed + 2)
        self.batch_steps = cfg.rollout_steps * self.B * self.world
        self.num_updates = max(1, math.ceil(cfg.total_steps / self.batch_steps))
        self.global_step = 0
        self.update = 0
        self.recorder = recorder
        self.stop_requested = False
        self.signalled = False  # SIGINT or SIGTERM seen, not yet acted on (Trainer.train)
        # Carried across rollouts (and saved in checkpoints):
        self.obs = self.env.reset()
        if cfg.stagger_episodes:
            self.env.stagger(np.random.default_rng(seed + 3))
        self.hidden = self.net.initial_state(self.B, self.device)
        self.next_start = torch.ones(self.B, dtype=torch.bool, device=self.device)
        (N, F), H = self.obs.nodes.shape[-2:], self.hidden.shape[-1]  # N: a mixture's largest
        self.rollout_shape = RolloutShape(cfg.rollout_steps, self.B, self.obs.lidar.shape[-1], N, F, STATE_DIM, H, cfg.chunk_len)
        self.ep_return = np.zeros(self.B)
        self.wall_time = 0.0  # seconds of rollouts and updates, over every session of the run
        self.elapsed_before = 0.0  # seconds from start to end of the sessions before a resume
        self.saved_step: int | None = None  # global step of the last training checkpoint written or restored
        self.time_rollout = self.time_update = 0.0  # seconds spent in each, for the benchmark
        self.time_collect = 0.0  # with overlap: the rollout process's own seconds of collecting
        # The other processes of a data-parallel run (rank 0 starts them; a worker's link is set
        # by hamron.train.workers once it has set up).
        self.workers: WorkerGroup | None = None
        self.stop_requested_by_all = False  # an agreed stop: every worker has left its loop
        self.collective: Collective | None = None
        if self.world > 1 and rank == 0:
            self.workers = WorkerGroup(cfg, self.run_dir, self.scenario, self.net_config, resume, self.mix_scenarios)
            self.collective = self.workers.collective
        # With overlap, the process that collects the rollouts (hamron.train.overlap); this
        # process's own environments then stay where they started, unused.
        self.collector: RolloutProcess | None = None
        if cfg.overlap:
            if self.device.type != "cpu":
                raise ValueError(f"overlap: the rollout process shares the rollouts in CPU memory; it does not run with device {self.device.type!r}")
            setup = trainer_setup(cfg, self.run_dir, self.scenario, self.net_config, resume, self.mix_scenarios)
            self.collector = RolloutProcess(setup, self.rollout_shape, self.net.num_parameters())
            self.collector.set_weights(self.net.parameters())

    def close(self) -> None:
        """End the rollout process of an overlapped run, and the worker processes of a
        data-parallel run (they stop with the budget or an agreed stop, which this waits for);
        nothing to do with one process."""
        if self.collector is not None:
            self.collector.close()
            self.collector = None
        if self.workers is not None:
            if self.update < self.num_updates and not self.stop_requested_by_all:
                with contextlib.suppress(RuntimeError):  # a worker that failed has broken the group
                    self.collective.agree(True)  # the workers wait at the start of the next update: end them
            self.workers.close()
            self.workers = None

    def __enter__(self) -> Trainer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------------- rollout
    @torch.no_grad()
    def collect(self, out: Buffers | None = None) -> Rollout:
        """Step the environments ``rollout_steps`` times with the current policy; the steps go
        into ``out`` where given (every element is written), into new buffers otherwise."""
        cfg, dev = self.cfg, self.device
        buf = Buffers.allocate(self.rollout_shape, zeros_on(dev)) if out is None else out
        log = EpisodeLog(dt=self.scenario.sim.dt)
        returns: list[float] = []
        term_sums = {k: 0.0 for k in REWARD_TERMS}
        chunk_h = []
        finals: list[tuple[torch.Tensor, ...]] = []  # truncated agents' final observations, bootstrapped after the loop
        for t in range(cfg.rollout_steps):
            if t % cfg.chunk_len == 0:
                chunk_h.append(self.hidden.clone())
            lidar, state, nodes, mask, active = obs_tensors(self.obs, dev)
            buf.lidar[t], buf.state[t], buf.nodes[t], buf.mask[t] = lidar, state, nodes, mask
            buf.valid[t] = active.float()
            buf.starts[t] = self.next_start
            noise = sample_gumbel((self.B, mask.shape[1], 2), self.sample_gen).to(dev)
            buf.noise[t] = noise
            out = self._act(lidar, state, nodes, mask, self.hidden, deterministic_mask=False, gumbel_noise=noise)
            std = out.log_std.exp()
            action = out.mean + std * torch.randn(out.mean.shape, generator=self.sample_gen).to(dev)
            logp = out.dist().log_prob(action).sum(-1)
            buf.actions[t], buf.logprobs[t], buf.values[t] = action, logp, out.value
            executed = clip_to_speed(action, state).cpu().numpy().astype(np.float64)
            self.obs, reward, terminated, truncated, info = self.env.step(executed.reshape(self.E, self.R, 2))
            r = reward.reshape(-1)
            trunc = truncated.reshape(-1)
            h_next = out.h_new
            buf.rewards[t] = torch.as_tensor(r * cfg.reward_scale, dtype=torch.float32, device=dev)
            if trunc.any() and info["final_obs"] is not None:
                finals.append(self._final_inputs(t, info, h_next, trunc))
            done = (terminated | truncated).reshape(-1)
            buf.dones[t] = torch.as_tensor(done, dtype=torch.float32, device=dev)
            reset = torch.as_tensor(info["reset_agents"].reshape(-1), device=dev)
            self.hidden = torch.where(reset.unsqueeze(-1), 0.0, h_next)
            self.next_start = reset
            self.ep_return += r
            ended = info["outcome"].reshape(-1) != 0
            returns += self.ep_return[ended].tolist()
            self.ep_return[ended | info["reset_agents"].reshape(-1)] = 0.0
            # A robot respawned mid-episode and cut off by the episode's end is not a timeout.
            full = (info["outcome"] != TIMEOUT) | (info["ep_steps"] >= self.max_steps[:, None])
            log.add_info(info, where=full)
            for k in REWARD_TERMS:
                term_sums[k] += float(info[k].sum())
        if finals:
            self._add_final_values(buf.rewards, finals)
        lidar, state, nodes, mask, _ = obs_tensors(self.obs, dev)
        out = self.net(lidar, state, nodes, mask, self.hidden, deterministic_mask=True)
        self.global_step += self.batch_steps
        stats = {f"{k}": v / (cfg.rollout_steps * self.B) for k, v in term_sums.items()}
        if len(log):
            m = log.summary()
            stats.update({
                "charts/success_rate": m["success"].mean, "charts/collision_rate": m["collision"].mean,
                "charts/timeout_rate": m["timeout"].mean, "charts/intrusion_ratio": m["intrusion_ratio"].mean,
                "charts/intrusion_ratio_pred": m["intrusion_ratio_pred"].mean,
                "charts/collision_human_rate": m["collision_human"].mean, "charts/collision_robot_rate": m["collision_robot"].mean,
                "charts/collision_obstacle_rate": m["collision_obstacle"].mean, "charts/collision_wall_rate": m["collision_wall"].mean,
                "charts/episodic_return": float(np.mean(returns)), "charts/episodes": float(len(log)),
            })  # fmt: skip
        return Rollout(buffers=buf, chunk_h=torch.stack(chunk_h), next_value=out.value, stats=stats)

    def _final_inputs(self, t: int, info: dict, h_next: torch.Tensor, trunc: np.ndarray) -> tuple[torch.Tensor, ...]:
        """What V(final observation) of step ``t``'s truncated agents needs, one row per such
        agent: ``(steps, agents, lidar, state, nodes, mask, h)`` with ``steps`` = t, their final
        observations (copies: the simulator may reuse its arrays) and pre-reset hidden states."""
        done_envs = np.flatnonzero(info["env_done"])
        agents = (done_envs[:, None] * self.R + np.arange(self.R)).reshape(-1)  # final_obs's rows
        rows = np.flatnonzero(trunc[agents])  # terminated agents do not bootstrap
        lidar, state, nodes, mask, _ = obs_tensors(info["final_obs"], self.device)
        agents_t, rows = torch.as_tensor(agents[rows], device=self.device), torch.as_tensor(rows, device=self.device)
        steps = torch.full((len(rows),), t, dtype=torch.long, device=self.device)
        return steps, agents_t, lidar[rows], state[rows], nodes[rows], mask[rows], h_next[agents_t]

    def _add_final_values(self, rewards: torch.Tensor, finals: list[tuple[torch.Tensor, ...]]) -> None:
        """Add gamma * V(final observation) to the rewards ``[T, B]`` of the truncated agents, all
        steps of the rollout in one forward pass (the network does not change during a rollout;
        one call instead of one per step that had truncations: about 11% of the rollout's time)."""
        steps, agents, lidar, state, nodes, mask, h = (torch.cat(x) for x in zip(*finals, strict=True))
        if len(agents) == 0:
            return
        out = self.net(lidar, state, nodes, mask, h, deterministic_mask=True)
        rewards[steps, agents] += self.cfg.gamma * out.value.float()

    # ------------------------------------------------------------------------ update
    def learn(self, rollout: Rollout) -> dict[str, float]:
        """The PPO update on ``rollout`` (epochs x minibatches of GRU sequences)."""
        cfg, buf = self.cfg, rollout.buffers
        if cfg.anneal_lr:
            frac = 1.0 - self.update / self.num_updates
            for g in self.opt.param_groups:
                g["lr"] = frac * cfg.learning_rate
        adv, ret = gae(buf.rewards, buf.values, buf.dones, rollout.next_value, cfg.gamma, cfg.gae_lambda)
        L = cfg.chunk_len
        data = {f.name: sequences(getattr(buf, f.name), L) for f in fields(buf)}
        data["adv"], data["ret"] = sequences(adv, L), sequences(ret, L)
        h0 = rollout.chunk_h.reshape(-1, rollout.chunk_h.shape[-1])
        n_seq = h0.shape[0]
        prox = rollout.proximal
        stats: dict[str, list[float]] = {k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "grad_norm")}
        self.net.train()
        for epoch in range(cfg.update_epochs):
            order = prox.order if prox is not None and epoch == 0 else self.shuffle_rng.permutation(n_seq)
            for k, part in enumerate(minibatches(order, cfg.num_minibatches)):
                idx = torch.as_tensor(part, device=self.device)
                d = {key: v[:, idx] for key, v in data.items()}
                if prox is not None:  # minibatch k's are in once k + 1 are (all of them after the first epoch)
                    d["prox"] = prox.log_probs(k + 1)[:, idx]
                loss, terms = self._loss_fn(self.net, d, h0[idx])
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                if self.collective is not None:
                    self.collective.average_gradients(self.net.parameters())
                grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.max_grad_norm)  # before clipping
                self.opt.step()
                for k, v in terms.items():
                    stats[k].append(v.item())
                stats["grad_norm"].append(grad_norm.item())
            if cfg.target_kl is not None and np.mean(stats["approx_kl"][-cfg.num_minibatches :]) > cfg.target_kl:
                break
        self.update += 1
        y, v = ret.flatten(), buf.values.flatten()
        var_y = torch.var(y)
        out = {f"losses/{k}": float(np.mean(x)) for k, x in stats.items()}
        out["losses/policy_lag_kl"] = self._policy_lag(stats, data, prox)
        out["losses/explained_variance"] = float("nan") if var_y == 0 else float(1 - torch.var(y - v) / var_y)
        out["charts/learning_rate"] = self.opt.param_groups[0]["lr"]
        return out

    @staticmethod
    def _policy_lag(stats: dict[str, list[float]], data: dict[str, torch.Tensor], prox) -> float:
        """The approximate KL between the policy that collected the rollout and the one the
        update started from: with overlap, over the whole rollout from the proximal
        log-probabilities; without, the first minibatch's before any step (0 up to rounding)."""
        if prox is None:
            return stats["approx_kl"][0]
        w = data["valid"]
        return float(masked_mean(kl_terms(prox.log_probs() - data["logprobs"]), w, w.sum().clamp_min(1.0)))

    # --------------------------------------------------------------------- run loop
    def train(self, progress: bool = True, stop_after: int | None = None) -> dict[str, float]:
        """Run until the budget is spent or a stop is requested (a signal, or ``stop_after``
        updates in this call); checkpoints on the way and when stopping."""
        cfg = self.cfg
        stop_at = None if stop_after is None else self.update + stop_after
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def request_stop(signum, frame):
            # Taken up at the next save decision (run_update), never between that decision and
            # the loop's test: a stop there would leave without the checkpoint.
            self.signalled = True

        for s in previous:
            signal.signal(s, request_stop)
        lead = self.rank == 0  # the process that writes the run folder
        bar = tqdm(total=self.num_updates * self.batch_steps, initial=self.global_step, unit="step", disable=not (progress and lead), dynamic_ncols=True)
        progress_file = ProgressWriter(self.run_dir) if lead else None
        last: dict[str, float] = {}
        failed = False
        try:
            while self.update < self.num_updates and not self.stop_requested:
                pause = stop_at is not None and self.update + 1 >= stop_at
                stats, save = self.run_update(save=pause)
                if not stats:  # rank 0 closed the run
                    break
                last = {**last, **stats}
                if self.recorder is not None:
                    if self.update % cfg.log_every == 0:
                        self.recorder.log_scalars(self.global_step, stats)
                    if self.update % cfg.eval_every == 0:
                        self.record_evaluation()
                if pause:
                    self.stop_requested = True
                bar.update(self.batch_steps)
                bar.set_postfix(
                    sps=f"{stats['charts/SPS']:.0f}",
                    success=f"{last.get('charts/success_rate', float('nan')):.2f}",
                    collision=f"{last.get('charts/collision_rate', float('nan')):.2f}",
                )
                if save:
                    # The recording first: a kill between the two then repeats this update's
                    # scalars on resume instead of losing them (the checkpoint would be past them).
                    if self.recorder is not None:
                        self.recorder.flush()  # merges this session's part into train.rrd
                    self.save()
                if lead and cfg.snapshot_every is not None and self.update % cfg.snapshot_every == 0:
                    self.save_snapshot()
                if progress_file is not None:
                    progress_file.add_update(stats, self.batch_steps, self.batch_steps / stats["charts/SPS"])
                    self._write_progress(progress_file, "running")
        except BaseException as e:
            failed = True
            stopped = isinstance(e, KeyboardInterrupt)
            with contextlib.suppress(Exception):  # the first error is the one to report
                if progress_file is not None:
                    self._write_progress(progress_file, "stopped" if stopped else "failed")
            raise
        finally:
            bar.close()
            if failed and self.workers is not None:
                self.workers.close(timeout=0.0)  # they wait on this process, which will not come back
                self.workers = None
            for s, h in previous.items():
                signal.signal(s, h)
            if self.recorder is not None:
                # After a failure (a full disk fails the recording too) the first error is the one to report.
                with contextlib.suppress(Exception) if failed else contextlib.nullcontext():
                    self.recorder.flush()
        if progress_file is not None:
            self._write_progress(progress_file, "finished" if self.update >= self.num_updates else "stopped")
        return last

    def run_update(self, save: bool = False) -> tuple[dict[str, float], bool]:
        """One rollout and its PPO update: the statistics (over all processes) and whether a
        checkpoint is due now (every ``checkpoint_every`` updates, at the end of the budget, on a
        stop, or when ``save`` asks for one). With workers, the processes agree on stopping and
        saving here, since a signal may reach only one of them."""
        cfg, c = self.cfg, self.collective
        if c is not None:
            # Start together: a worker waits here, not in a half-done update, while rank 0 is busy
            # elsewhere (between two calls of a benchmark, say), and learns here that rank 0 closed.
            (closed,) = c.agree(False)
            if closed:
                self.stop_requested = True
                return {}, False
        t0 = time.perf_counter()
        rollout = self.collect() if self.collector is None else self._take_rollout()
        t1 = time.perf_counter()
        stats = {**rollout.stats, **self.learn(rollout)}
        t2 = time.perf_counter()
        self.time_rollout += t1 - t0
        self.time_update += t2 - t1
        self.wall_time += t2 - t0
        stats["charts/SPS"] = self.batch_steps / (t2 - t0)
        self.stop_requested = self.stop_requested or self.signalled
        save = save or self.stop_requested or self.update % cfg.checkpoint_every == 0 or self.update == self.num_updates
        if c is not None:
            self.stop_requested, save = c.agree(self.stop_requested, save)
            self.stop_requested_by_all = self.stop_requested
            save = save or self.stop_requested
            everyone = c.gather("stats", stats)
            if everyone is not None:
                stats = merge_stats(everyone)
        return stats, save

    def _take_rollout(self) -> Rollout:
        """With overlap: the rollout the rollout process collected during the update before
        (with the weights from before it); then the rollout process computes its proximal
        log-probabilities under the weights of now, and collects the next rollout with them,
        unless the budget ends with this update."""
        rollout, seconds = self.collector.take()
        self.time_collect += seconds
        self.global_step += self.batch_steps
        self.collector.set_weights(self.net.parameters())
        order = self.shuffle_rng.permutation(self.rollout_shape.num_sequences)  # the first epoch's, as learn() would draw it
        rollout.proximal = self.collector.start_proximal(order, self.cfg.num_minibatches)
        if self.update + 1 < self.num_updates:
            self.collector.start()
        return rollout

    def settle(self) -> None:
        """With overlap, wait for the rollout under way (counted as rollout time): a benchmark
        that pauses this trainer for another then times neither on the other's time."""
        if self.collector is not None:
            t0 = time.perf_counter()
            self.collector.settle()
            dt = time.perf_counter() - t0
            self.time_rollout += dt
            self.wall_time += dt

    def _write_progress(self, writer: ProgressWriter, status: Status) -> None:
        writer.write(status, self.global_step, self.num_updates * self.batch_steps, self.update, self.num_updates, self.saved_step)

    def record_evaluation(self, seed: int = 12345) -> None:
        """One deterministic evaluation episode, drawn into the recording; with a scenario mixture
        one per component of weight > 0 (episode k: the k-th), and each one's success and
        collision rate over its robots logged as ``scenarios/NAME/success_rate`` and
        ``scenarios/NAME/collision_rate`` (NAME: the component's scenario name)."""
        if self.mix_scenarios is None:
            self._record_episode(self.scenario, seed)
            return
        scalars: dict[str, float] = {}
        weights = self.cfg.scenario_mix
        for k, sc in enumerate(sc for n, sc in self.mix_scenarios.items() if weights[n] > 0):
            m = self._record_episode(sc, seed, episode=k).summary()
            scalars[f"scenarios/{sc.name}/success_rate"] = m["success"].mean
            scalars[f"scenarios/{sc.name}/collision_rate"] = m["collision"].mean
        self.recorder.log_scalars(self.global_step, scalars)

    def _record_episode(self, scenario: Scenario, seed: int, episode: int | None = None) -> EpisodeLog:
        """Draw one deterministic episode on ``scenario`` into the recording; its robot-episodes."""
        from hamron.recording.world import WorldFrame

        env = VectorEnv(scenario, num_envs=1, seed=seed, end_mode="remove")
        obs = env.reset()
        policy = LearnedPolicy(scenario.sim, self.net, deterministic=True, device=self.device)
        self.net.train()  # LearnedPolicy switched it to eval(); the masks are chosen explicitly anyway
        log = EpisodeLog(dt=scenario.sim.dt)
        for k in range(scenario.sim.max_steps):
            state_before = env.state
            action = policy.act(obs.flat())
            frame = WorldFrame.from_state(
                env.sim, state_before, 0, obs.lidar[0], policy.last_attention, policy.last_keep, nodes=obs.nodes[0], mask=obs.mask[0]
            )  # the drawing the sandbox's recordings use too (hamron.recording.world)
            self.recorder.log_world(k * scenario.sim.dt, frame, self.global_step, episode=episode)
            obs, _, _, _, info = env.step(action.reshape(1, self.R, 2))
            log.add_info(info)
            if info["env_done"][0]:
                break
        return log

    # ------------------------------------------------------------------ checkpoints
    def payload(self, full: bool) -> dict[str, Any]:
        p: dict[str, Any] = {
            "arch": self.cfg.arch,
            "net_config": self.net_config.model_dump(),
            "scenario": self.scenario.model_dump(mode="json"),
            "train_config": self.cfg.model_dump(),
            "model": self.net.state_dict(),
            "progress": {"global_step": self.global_step, "update": self.update, "wall_time": self.wall_time, "elapsed_s": self.elapsed()},
        }
        if self.mix_scenarios is not None:  # the components, in order (their weights are train_config's)
            p["scenario_mix"] = [{"name": k, "scenario": sc.model_dump(mode="json")} for k, sc in self.mix_scenarios.items()]
        if full:
            p["optimizer"] = self.opt.state_dict()
            p.update(self.process_state())
            if self.collector is not None:  # the weights the next rollout is collected with
                p["behaviour_model"] = self.collector.behaviour_model(self.net.named_parameters())
        return p

    def rollout_state(self) -> dict[str, Any]:
        """What the rollouts carry from one to the next, as copies: the environments, the
        sampling RNG's state, the observations, GRU states and episode returns of the robots."""
        return {
            "env": self.env.state_dict(),
            "sample": self.sample_gen.get_state(),
            "carry": {
                "obs": {f.name: np.array(getattr(self.obs, f.name), copy=True) for f in fields(Observation)},
                "hidden": self.hidden.cpu().clone(), "next_start": self.next_start.cpu().clone(), "ep_return": self.ep_return.copy(),
            },
        }  # fmt: skip

    def process_state(self) -> dict[str, Any]:
        """What is this process's own in a training state: its environments, RNGs and carry
        (with overlap, the rollout process's, as of the next rollout not yet trained on)."""
        r = self.rollout_state() if self.collector is None else self.collector.state()
        rng = {"shuffle": self.shuffle_rng.bit_generator.state, "sample": r["sample"], "torch": torch.get_rng_state()}
        return {"env": r["env"], "rng": rng, "carry": r["carry"]}

    def save(self) -> Path:
        """Write the training checkpoint, then the policy export beside it (``policy.pt``: what
        the sandbox's ``run:NAME`` reloads while the run goes on); CheckpointWriteError leaves
        the previous files in place. With workers every process calls it at once: the workers
        send their states (and a fingerprint of their weights, which must equal rank 0's) and
        rank 0 writes them all into the one checkpoint."""
        path = self.run_dir / TRAINING_FILE
        if self.collective is not None:
            mine = {**self.process_state(), "weights": weights_digest(self.net.parameters())}
            everyone = self.collective.gather("state", mine)
            self.saved_step = self.global_step
            if everyone is None:
                return path
            for r, other in enumerate(everyone[1:], start=1):
                if other.pop("weights") != mine["weights"]:
                    raise RuntimeError(f"training worker {r}'s weights differ from rank 0's at update {self.update}")
            save_checkpoint(path, self.payload(full=True) | {"workers": everyone[1:]})
        else:
            save_checkpoint(path, self.payload(full=True))
        self.saved_step = self.global_step
        self.export_policy(self.run_dir / POLICY_FILE)
        return path

    def elapsed(self) -> float:
        """Seconds the run has taken so far, start-up, rollouts, updates, checkpoints and
        recording included: this session's since the trainer was made, plus the earlier
        sessions' up to the checkpoint it resumed from."""
        return self.elapsed_before + time.perf_counter() - self.created_at

    def save_snapshot(self) -> Path:
        """Keep the policy as it is now in ``snapshots/`` (its ``progress`` has both clocks)."""
        path = self.run_dir / SNAPSHOT_FOLDER / f"policy_{self.global_step:010d}.pt"
        save_checkpoint(path, self.payload(full=False))
        return path

    def export_policy(self, path: Path) -> Path:
        save_checkpoint(path, self.payload(full=False))
        return path

    def restore(self, data: dict[str, Any]) -> None:
        """Continue from a full training checkpoint (see :meth:`payload`)."""
        self.net.load_state_dict(data["model"])
        self.opt.load_state_dict(data["optimizer"])
        prog = data["progress"]
        self.global_step, self.update, self.wall_time = prog["global_step"], prog["update"], prog.get("wall_time", 0.0)
        self.elapsed_before = prog.get("elapsed_s", self.wall_time)
        self.saved_step = self.global_step
        if self.rank > 0:
            data = data["workers"][self.rank - 1]
        rng = data["rng"]
        self.env.load_state_dict(data["env"])
        self.shuffle_rng.bit_generator.state = rng["shuffle"]
        self.sample_gen.set_state(rng["sample"])
        torch.set_rng_state(rng["torch"])
        carry = data["carry"]
        self.obs = Observation(**carry["obs"])
        self.hidden = carry["hidden"].to(self.device)
        self.next_start = carry["next_start"].to(self.device)
        self.ep_return = carry["ep_return"]
        if self.collector is not None:  # it restored its own state from the checkpoint; now its weights
            behaviour = data.get("behaviour_model", data["model"])  # a run saved without overlap: its weights
            self.collector.set_weights(behaviour[name] for name, _ in self.net.named_parameters())

    @classmethod
    def from_checkpoint(cls, run_dir: Path, changes: dict[str, Any] | None = None, recorder=None) -> Trainer:
        """Continue the run in ``run_dir`` from its training checkpoint. ``changes``: settings to
        change (see :func:`~hamron.train.config.resume_config`; others must repeat the saved ones)."""
        for name in (TRAINING_FILE, POLICY_FILE, PROGRESS_FILE):  # what a writer killed mid-write left behind
            remove_stale_temporaries(Path(run_dir) / name)
        data = read_training_state(run_dir)
        cfg = resume_config(TrainConfig.model_validate(data["train_config"]), changes or {})
        net_config = parse_network_config(data.get("arch", DEFAULT_ARCH), data["net_config"])
        if "scenario_mix" in data:
            scenarios = {"mix_scenarios": mix_scenarios_of(data)}
        else:
            scenarios = {"scenario": Scenario.model_validate(data["scenario"])}
        trainer = cls(cfg, run_dir, net_config=net_config, recorder=recorder, resume=True, **scenarios)
        trainer.restore(data)
        return trainer


def training_scenario(scenario: Scenario, cfg: TrainConfig) -> Scenario:
    """``scenario`` as ``cfg`` trains on it: the global planner turned on where ``cfg.waypoints``
    (the goal in sight observed where ``cfg.goal_in_sight``), and the collision reward
    ``cfg.collision_reward`` where given; the scenario's own settings otherwise."""
    if cfg.collision_reward is not None:
        reward = scenario.sim.reward.model_copy(update={"collision": cfg.collision_reward})
        scenario = scenario.model_copy(update={"sim": scenario.sim.model_copy(update={"reward": reward})})
    if not cfg.waypoints:
        return scenario
    update = {"enabled": True} | ({"goal_in_sight": True} if cfg.goal_in_sight else {})
    return scenario.with_planner(scenario.sim.planner.model_copy(update=update))


def mix_scenarios_of(data: dict[str, Any]) -> dict[str, Scenario]:
    """The components of a mixture checkpoint (``payload``'s ``scenario_mix``), name -> scenario."""
    return {c["name"]: Scenario.model_validate(c["scenario"]) for c in data["scenario_mix"]}


def read_training_state(run_dir: Path) -> dict[str, Any]:
    """The full training checkpoint of ``run_dir`` (ValueError for a policy export)."""
    data = read_checkpoint(Path(run_dir) / TRAINING_FILE)
    if "optimizer" not in data:
        raise ValueError(f"{run_dir}: the checkpoint is a policy export, not a training state; cannot resume")
    return data
