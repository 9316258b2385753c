"""The JSON shapes of the sandbox's REST API, as pydantic models: the server declares them as
its routes' response models, so the OpenAPI page (``/docs``) documents every field.

Floats that can be undefined (a mean over nothing) are :data:`Finite`: nan and infinities become
null, as JSON has no such numbers.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, Field

from hamron.sim.metrics import finite_or_none

Finite = Annotated[float | None, BeforeValidator(finite_or_none)]
Point = tuple[float, float]


# --------------------------------------------------------------------------- the live world
class HumanState(BaseModel):
    index: int
    position: Point = Field(description="(m)")
    velocity: Point = Field(description="(m/s)")
    goal: Point
    radius: float


class RobotState(HumanState):
    yaw: float = Field(description="(rad)")
    active: bool = Field(description="Still in the world (false once it arrived or collided).")
    status: str = Field(description="'running', 'arrived', 'timeout' or 'collided (KIND)'.")
    outcome: str = Field(description="The simulator's outcome name ('running', 'success', 'collision_human', ...).")
    policy: str
    learned: bool = Field(description="The robot's policy exposes attention and keep (a HAMRON checkpoint).")


class ObstacleState(BaseModel):
    index: int
    position: Point
    radius: float


class WallState(BaseModel):
    index: int
    start: Point
    end: Point
    border: bool = Field(description="One of the arena's four border walls.")


class Totals(BaseModel):
    """Over every robot-episode finished since the sandbox started (the episode log of
    ``hamron simulate``)."""

    episodes: int = Field(description="Finished episodes.")
    robot_episodes: int
    successes: int
    collisions: int
    timeouts: int
    intrusion_ratio: Finite = Field(
        description="Percent of a robot's steps spent intruding, averaged over the finished robot-episodes "
        "(as hamron simulate reports it); null before the first one."
    )


class LiveMetrics(BaseModel):
    t: int = Field(description="Steps into the episode.")
    time_s: float = Field(description="Simulated time into the episode (s).")
    max_steps: int = Field(description="The episode ends after this many steps at the latest.")
    episode: int = Field(description="Episodes started since the sandbox started.")
    episode_over: bool = Field(description="Every robot finished, or max_steps reached: the last frame stays on screen.")
    running: int = Field(description="Robots of this episode still in the world.")
    arrived: int = Field(description="Robots of this episode that reached their goal.")
    collided: int = Field(description="Robots of this episode that collided (with anything).")
    timed_out: int = Field(description="Robots of this episode still on their way at max_steps.")
    episode_intrusion_ratio: float = Field(description="Percent of its steps each robot of this episode spent intruding, averaged over the robots.")
    total: Totals
    tick_rate: float = Field(description="Measured ticks per second over the last ticks (0 when paused).")


class WorldState(BaseModel):
    """The live world (``GET /api/state``)."""

    scenario: str = Field(description="The live scenario's name.")
    fixed: bool = Field(description="The scenario lists every entity (nothing drawn at random).")
    arena_size: float = Field(description="Side of the square arena (m), centred on the origin.")
    seed: int = Field(description="Seed of this episode's draw.")
    playing: bool
    speed: float = Field(description="Playback speed (x real time).")
    loop: bool
    selected: int = Field(description="The robot whose view the scene shows.")
    layout: int = Field(description="Changes when the world's layout (scenario, entity counts) changes.")
    robots: list[RobotState]
    humans: list[HumanState]
    obstacles: list[ObstacleState]
    walls: list[WallState]
    metrics: LiveMetrics


class Stepped(WorldState):
    stepped: int = Field(description="Steps done (fewer than asked when the episode ended).")


# ------------------------------------------------------------------------------- catalog
class Info(BaseModel):
    viser_url: str
    viser_port: int | None
    scenario: str
    docs: str


class ScenarioEntry(BaseModel):
    name: str
    shipped: bool = Field(description="Comes with hamron: read-only (save a copy under another name).")
    valid: bool
    description: str | None = None
    robots: int | None = None
    humans: int | None = None
    obstacles: int | None = None
    walls: int | None = None
    error: str | None = Field(None, description="Why the file is not a valid scenario.")


class CheckpointEntry(BaseModel):
    name: str
    path: str
    size_bytes: int
    modified: float = Field(description="(s since the epoch)")
    learned: bool
    shipped: bool = Field(description="Comes with hamron (read-only); else the workspace's own.")
    readable: bool = Field(True, description="The file loads as a hamron checkpoint; a robot can run it.")
    error: str | None = Field(None, description="Why the file cannot be used (when not readable).")


class RecordingEntry(BaseModel):
    name: str
    path: str
    size_bytes: int
    modified: float


class Policies(BaseModel):
    policies: list[str] = Field(description="Every policy a robot can run: the baselines, then the checkpoints.")
    best: str = Field(description="The policy the sandbox opens with.")


# -------------------------------------------------------------------------------- errors
class Problem(BaseModel):
    """A refusal that names no field (404: nothing by that name; 409: the item cannot change)."""

    detail: str


class ValidationIssue(BaseModel):
    loc: list[str | int] = Field(description="Where: 'body', 'path' or 'query', then the field's path.")
    msg: str
    type: str = Field(description="The kind of error ('finite_number', 'value_error', ...).")
    input: Any = Field(None, description="The refused value, when short; NaN and infinities as the strings 'NaN', 'Infinity', '-Infinity'.")
    ctx: dict[str, Any] | None = Field(None, description="The rule's parameters (a bound, a pattern).")


class ValidationProblem(BaseModel):
    """A 422: the request names fields that are missing, of the wrong type or out of range."""

    detail: list[ValidationIssue]


# ------------------------------------------------------------------------------- changes
class PolicySet(BaseModel):
    robot: int | Literal["all"] = Field(description="The robot index, or 'all'.")
    policy: str
    policies: list[str] = Field(description="Every robot's policy now.")


class ScenarioSaved(BaseModel):
    name: str
    path: str
    created: bool


class ScenarioDeleted(BaseModel):
    deleted: str


class EntityPlaced(BaseModel):
    kind: str
    index: int = Field(description="Its index in its group of the live scenario.")
    scenario: dict[str, Any] = Field(description="The live scenario after the edit.")


class EntityDeleted(BaseModel):
    # A list, not tuple[str, int]: schemathesis cannot read a mixed-type prefixItems (same JSON).
    deleted: list[str | int] = Field(min_length=2, max_length=2, description="[kind, index] of the entity deleted.")
    scenario: dict[str, Any]


__all__ = [
    "CheckpointEntry", "EntityDeleted", "EntityPlaced", "Finite", "HumanState", "Info", "LiveMetrics",
    "ObstacleState", "Policies", "PolicySet", "Problem", "RecordingEntry", "RobotState", "ScenarioDeleted",
    "ScenarioEntry", "ScenarioSaved", "Stepped", "Totals", "ValidationIssue", "ValidationProblem", "WallState",
    "WorldState",
]  # fmt: skip
