"""Training configuration: one typed model whose field descriptions are ``hamron train --help``."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hamron.policy.base import Arch
from hamron.sim.config import MAX_REWARD, SEED_MAX


class TrainConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN or inf in a float is refused by name

    arch: Arch = Field(
        "hamron",
        description="Policy network: 'hamron' (the paper's), or the baselines of its Table I, 'lidar_nav' (Fan et al.: stacked LiDAR scans, goal, velocity) and 'height' (Liu et al.: crowd attention, LiDAR, GRU); docs/training.md, Table I.",
    )
    scenario: str = Field("paper_default", description="Scenario name (shipped, or scenarios/NAME.json in the current folder) or JSON file.")
    scenario_mix: dict[str, Annotated[float, Field(ge=0)]] | None = Field(
        None,
        description="Train across layouts: scenario names (as for scenario) with weights, e.g. paper_default=0.4,corridor=0.2,doorway=0.2,dense_crowd=0.2; each environment is drawn from one of them, in shares of num_envs / workers proportional to the weights (largest remainders, at least one per scenario of weight > 0). Replaces scenario (docs/training.md, Training across layouts).",
    )
    robots: int | None = Field(3, ge=1, description="Robots per environment (None: the scenario's; with scenario_mix, every scenario's).")
    waypoints: bool = Field(
        False,
        description="Turn the global planner on (sim.planner.enabled) in the training scenario: the robots steer at waypoints along a path on the static map, and the checkpoint takes it wherever it runs (docs/design.md, Global waypoints).",
    )
    goal_in_sight: bool = Field(
        False,
        description="With waypoints: a robot that could drive straight to its goal without touching a wall or a polygon obstacle observes the goal itself instead of the waypoint (sim.planner.goal_in_sight).",
    )
    collision_reward: float | None = Field(
        None,
        ge=-MAX_REWARD,
        le=MAX_REWARD,
        description="r_c, the reward on a collision (sim.reward.collision), in every training scenario in place of the scenario's own (None: the scenario's; the paper's is -1). Training only: what the policy is evaluated on does not depend on it.",
    )
    init_from: str | None = Field(
        None,
        description="Start from the network of this checkpoint (a name, as for hamron simulate --policy, or a path) instead of a fresh initialisation; its architecture must be arch's, and the optimiser starts fresh: fine-tunes a trained policy on other scenarios.",
    )
    total_steps: int = Field(10_000_000, ge=1, description="Training budget in robot-steps (agent transitions).")
    seed: int = Field(0, ge=0, le=SEED_MAX, description="Seed of the environments, the network initialisation and sampling.")
    device: str = Field("cpu", description="Torch device: 'cpu', 'cuda' or 'auto' (a GPU when present).")
    threads: int = Field(1, ge=1, description="Torch CPU threads (1 avoids slow small ops on a busy machine).")
    workers: int = Field(
        1, ge=1, le=64,
        description="Data-parallel processes, each with num_envs / workers environments and its own threads; gradients are averaged (on 2 cores, 2 at 1 thread each ran at 0.87x of one process at 2 threads with compile both; docs/training.md, Speed).",
    )  # fmt: skip
    overlap: bool = Field(
        False,
        description="Collect each rollout in a second process while the update trains on the previous one, with the weights from before that update: every rollout is one update old when trained on (the lag is logged as losses/policy_lag_kl). With threads 1 the two processes take one core each, and the update sets the pace (docs/training.md, Speed). CPU only; not with workers.",
    )

    num_envs: int = Field(
        64, ge=1, description="Parallel environments E; agents per rollout step = E x robots (64: inference in batches twice as large as with 32, so faster rollouts; docs/training.md, Speed)."
    )
    rollout_steps: int = Field(32, ge=2, description="Steps T collected per environment between updates (E x T x robots samples per update).")
    chunk_len: int = Field(16, ge=1, description="Length of the GRU sequences the update trains on (divides T).")
    stagger_episodes: bool = Field(
        True,
        description="Start each environment's first episode at a random step, so that the environments do not all reset together (every episode runs max_steps) and each rollout mixes all phases of an episode.",
    )
    num_minibatches: int = Field(12, ge=1, description="Minibatches per epoch (12 x 1 epoch: as many gradient steps per rollout as 6 x 2 and 4 x 3).")
    update_epochs: int = Field(
        1, ge=1, description="Passes over each rollout (1 with 12 minibatches: half the update's work of 2 x 6, and about as good a policy at 10M steps; 2 with 4 learned far slower; docs/training.md)."
    )

    learning_rate: float = Field(8e-4, gt=0, description="Adam learning rate (initial, when annealed).")
    anneal_lr: bool = Field(True, description="Anneal the learning rate linearly to 0 over the budget.")
    gamma: float = Field(0.99, gt=0, le=1, description="Discount factor.")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda.")
    clip_coef: float = Field(0.2, gt=0, description="PPO surrogate clipping.")
    clip_vloss: bool = Field(
        False,
        description="Clip the value loss around the rollout's values (by clip_coef). Off: on paper_default, whose returns reach about 10, two of four seeds stalled with it on and none without.",
    )
    vf_coef: float = Field(0.5, ge=0, description="Value loss coefficient.")
    ent_coef: float = Field(0.0, ge=0, description="Entropy bonus coefficient.")
    max_grad_norm: float = Field(0.5, gt=0, description="Gradient-norm clipping.")
    target_kl: float | None = Field(None, description="Stop an update's epochs early past this approx-KL (None: never).")
    norm_adv: bool = Field(True, description="Normalise advantages per minibatch.")
    reward_scale: float = Field(1.0, gt=0, description="Rewards are multiplied by this before learning.")
    precision: Literal["auto", "float32", "bfloat16"] = Field(
        "auto",
        description="Autocast dtype of the update's forward pass; auto: bfloat16 where the hardware computes it natively (a CPU with AMX or AVX512-BF16, a CUDA device that supports it), float32 elsewhere, where bfloat16 is emulated and the update ran 8.5x slower (docs/training.md, Speed).",
    )

    compile: Literal["none", "inference", "update", "both"] = Field(
        "none",
        description="torch.compile (inductor) the rollout's inference, the update's loss (forward and backward), or both: 1.02-1.13x end to end, changes results in the last bits, costs 15-90 s of compilation at the start (docs/training.md, Speed).",
    )

    checkpoint_every: int = Field(10, ge=1, description="Save a checkpoint every N updates (a kill -9 loses at most this).")
    eval_every: int = Field(25, ge=1, description="Draw one evaluation episode in the recording every N updates.")
    log_every: int = Field(1, ge=1, description="Log scalars every N updates.")
    snapshot_every: int | None = Field(
        None, ge=1, description="Also keep the policy every N updates in RUN/snapshots/ (None: never), e.g. for the time to a target (bench/time_to_target.py)."
    )

    @model_validator(mode="after")
    def _envs_split_over_workers(self) -> TrainConfig:
        if self.num_envs % self.workers:
            raise ValueError(f"workers: {self.workers} processes cannot share num_envs = {self.num_envs} environments evenly")
        return self

    @model_validator(mode="after")
    def _overlap_in_one_process(self) -> TrainConfig:
        if self.overlap and self.workers > 1:
            raise ValueError("overlap: the rollout process serves one trainer; it does not combine with workers > 1")
        return self

    @model_validator(mode="after")
    def _goal_in_sight_needs_waypoints(self) -> TrainConfig:
        if self.goal_in_sight and not self.waypoints:
            raise ValueError("goal_in_sight: it changes the waypoints, so it needs waypoints on")
        return self

    @model_validator(mode="after")
    def _mixture_weights(self) -> TrainConfig:
        if self.scenario_mix is not None:  # each weight is finite and >= 0 (its type)
            if sum(self.scenario_mix.values()) <= 0:
                raise ValueError("scenario_mix: give at least one scenario with a weight > 0")
            k, local = sum(w > 0 for w in self.scenario_mix.values()), self.num_envs // self.workers
            if local < k:
                raise ValueError(
                    f"scenario_mix: {k} scenarios with weight > 0 need at least {k} environments in each process,"
                    f" not {local} (num_envs {self.num_envs} / workers {self.workers})"
                )
        return self


# The settings a resumed run may change: when it stops, saves and records, how many threads it
# runs on, what it compiles, the update's autocast dtype (a run resumed on a machine without
# native bfloat16 may switch to float32) and whether rollouts overlap the update. A checkpoint
# holds the same state either way (the environments after the last rollout trained on). None of
# them changes what one update computes from the checkpoint beyond rounding, except overlap,
# which collects the rollouts with weights one update older (the step budget does re-time the
# learning-rate annealing, as a longer run would; another thread count, compile, precision or
# overlap setting makes the run no longer bit-identical to an uninterrupted one).
CHANGEABLE_ON_RESUME = frozenset(
    {"total_steps", "checkpoint_every", "eval_every", "log_every", "snapshot_every", "threads", "compile", "precision", "overlap"}
)


class ResumeConflict(ValueError):
    """A setting given on resume differs from the one the run was trained with."""

    def __init__(self, field: str, saved: object, given: object):
        super().__init__(f"{field}: the run was trained with {saved!r}, not {given!r}")
        self.field, self.saved, self.given = field, saved, given


def resume_config(saved: TrainConfig, given: dict[str, object]) -> TrainConfig:
    """The configuration a resumed run continues with: ``saved`` with the fields of
    :data:`CHANGEABLE_ON_RESUME` in ``given`` applied. Any other field of ``given`` must repeat
    its saved value (after validation, so ``--learning-rate 0.0008`` repeats ``8e-4``), or
    :class:`ResumeConflict` is raised for the first that does not."""
    merged = TrainConfig.model_validate(saved.model_dump() | given)
    for name in given:
        if name not in CHANGEABLE_ON_RESUME and getattr(merged, name) != getattr(saved, name):
            raise ResumeConflict(name, getattr(saved, name), getattr(merged, name))
    return merged
