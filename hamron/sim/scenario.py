"""Scenario files: one pydantic schema shared by the CLI, the training code, the API and the editor.

A scenario describes the world (arena, walls, obstacles, humans, robots) and may override the
simulator settings (``sim``). Each entity group lists *fixed* entities and/or asks for *random*
ones drawn at every reset (the paper's default scenario is all random). Unknown keys are refused,
so a misspelt key fails loudly. Coordinates are world-frame metres, origin at the arena centre.
Every number is finite (NaN and infinities are refused with the field's name) and bounded, so
the world checks below compare real numbers and never overflow, and a reset stays affordable.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hamron.files import atomic_write_text
from hamron.sim.config import SimConfig
from hamron.sim.geometry import point_segment_distance
from hamron.workspace import Workspace, scenario_entries

NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
MAX_ARENA = 200.0  # m
MAX_PER_GROUP = 256  # walls, obstacles, humans or robots, fixed and random together

Vec2 = tuple[float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Wall(_Strict):
    start: Vec2 = Field(description="First end point (m).")
    end: Vec2 = Field(description="Second end point (m).")

    @model_validator(mode="after")
    def _not_degenerate(self) -> Wall:
        if math.dist(self.start, self.end) < 1e-6:
            raise ValueError("a wall needs two distinct end points")
        return self


class Obstacle(_Strict):
    x: float
    y: float
    radius: float = Field(gt=0, le=MAX_ARENA, description="Radius of the circular obstacle (m).")


class RandomObstacles(_Strict):
    count: int = Field(0, ge=0, le=MAX_PER_GROUP, description="Number of obstacles drawn at random at each reset.")
    radius_min: float = Field(0.2, gt=0, le=MAX_ARENA, description="Smallest radius (m).")
    radius_max: float = Field(0.8, gt=0, le=MAX_ARENA, description="Largest radius (m).")

    @model_validator(mode="after")
    def _range(self) -> RandomObstacles:
        if self.radius_max < self.radius_min:
            raise ValueError("radius_max must be >= radius_min")
        return self


class Obstacles(_Strict):
    fixed: list[Obstacle] = Field(default_factory=list, max_length=MAX_PER_GROUP)
    random: RandomObstacles = Field(default_factory=RandomObstacles)


class Agent(_Strict):
    start: Vec2 = Field(description="Start position (m).")
    goal: Vec2 = Field(description="Goal position (m).")


class Humans(_Strict):
    mode: Literal["circle_crossing", "square_crossing", "static"] = Field(
        "circle_crossing",
        description=(
            "How random humans are drawn: 'circle_crossing' (start on a circle, goal on the"
            " opposite side), 'square_crossing' (start on one side, goal on the other), 'static'"
            " (standing still)."
        ),
    )
    count: int = Field(0, ge=0, le=MAX_PER_GROUP, description="Number of humans drawn at random at each reset.")
    fixed: list[Agent] = Field(
        default_factory=list, max_length=MAX_PER_GROUP, description="Humans walking back and forth between start and goal."
    )


class Robots(_Strict):
    count: int = Field(0, ge=0, le=MAX_PER_GROUP, description="Number of robots with random start and goal.")
    fixed: list[Agent] = Field(default_factory=list, max_length=MAX_PER_GROUP)


class Scenario(_Strict):
    name: str = Field(description="Scenario name (letters, digits, '_' and '-').")
    description: str = Field("", max_length=4096)
    arena_size: float = Field(12.0, gt=0, le=MAX_ARENA, description="Side of the square arena (m), walls on its border.")
    walls: list[Wall] = Field(default_factory=list, max_length=MAX_PER_GROUP, description="Extra straight walls.")
    obstacles: Obstacles = Field(default_factory=Obstacles)
    humans: Humans = Field(default_factory=Humans)
    robots: Robots = Field(default_factory=Robots)
    sim: SimConfig = Field(default_factory=SimConfig, description="Simulator settings.")

    @property
    def num_robots(self) -> int:
        return len(self.robots.fixed) + self.robots.count

    @property
    def num_humans(self) -> int:
        return len(self.humans.fixed) + self.humans.count

    @property
    def num_obstacles(self) -> int:
        return len(self.obstacles.fixed) + self.obstacles.random.count

    @model_validator(mode="after")
    def _check_world(self) -> Scenario:
        if not NAME_PATTERN.match(self.name):
            raise ValueError(f"name {self.name!r}: use 1-64 letters, digits, '_' or '-'")
        if self.num_robots < 1:
            raise ValueError("robots: a scenario needs at least one robot (fixed or count)")
        for group, n in (("obstacles", self.num_obstacles), ("humans", self.num_humans), ("robots", self.num_robots)):
            if n > MAX_PER_GROUP:
                raise ValueError(f"{group}: {n} fixed and random together, more than {MAX_PER_GROUP}")
        half = self.arena_size / 2
        rr, hr = self.sim.robot.radius, self.sim.human.radius

        def inside(p: Vec2, margin: float, where: str) -> None:
            if abs(p[0]) > half - margin or abs(p[1]) > half - margin:
                raise ValueError(f"{where} {tuple(p)} is outside the arena (half size {half} m, margin {margin} m)")

        for i, w in enumerate(self.walls):
            inside(w.start, 0.0, f"walls[{i}].start")
            inside(w.end, 0.0, f"walls[{i}].end")
        for i, o in enumerate(self.obstacles.fixed):
            inside((o.x, o.y), 0.0, f"obstacles.fixed[{i}]")
        points: list[tuple[str, Vec2, float]] = []
        for group, radius in (("humans", hr), ("robots", rr)):
            for i, a in enumerate(getattr(self, group).fixed):
                inside(a.start, radius, f"{group}.fixed[{i}].start")
                inside(a.goal, radius, f"{group}.fixed[{i}].goal")
                points += [(f"{group}.fixed[{i}].start", a.start, radius), (f"{group}.fixed[{i}].goal", a.goal, radius)]
        for where, p, radius in points:
            for j, o in enumerate(self.obstacles.fixed):
                if math.dist(p, (o.x, o.y)) < o.radius + radius:
                    raise ValueError(f"{where} {tuple(p)} is inside obstacles.fixed[{j}] (or touches it)")
            for j, w in enumerate(self.walls):
                if point_segment_distance(*p, *w.start, *w.end) < radius:
                    raise ValueError(f"{where} {tuple(p)} touches walls[{j}]")
        starts = [(f"robots.fixed[{i}].start", a.start) for i, a in enumerate(self.robots.fixed)]
        starts += [(f"humans.fixed[{i}].start", a.start) for i, a in enumerate(self.humans.fixed)]
        for i in range(len(starts)):
            for j in range(i):
                if math.dist(starts[i][1], starts[j][1]) < 2 * max(rr, hr):
                    raise ValueError(f"{starts[i][0]} overlaps {starts[j][0]}")
        # A cheap feasibility bound for random generation: the bodies to place (with clearance)
        # must not need more than half of the free area, or rejection sampling would stall.
        ro = self.obstacles.random
        need = ro.count * math.pi * (ro.radius_max + 0.1) ** 2
        need += (self.humans.count + self.robots.count) * 2 * math.pi * (max(rr, hr) + 0.1) ** 2
        free = self.arena_size**2 - sum(math.pi * o.radius**2 for o in self.obstacles.fixed)
        if need > 0.5 * free:
            raise ValueError(
                f"too crowded: the random obstacles, humans and robots need about {need:.1f} m^2"
                f" but the arena has {free:.1f} m^2 free; use fewer or smaller entities"
            )
        if ro.radius_max * 2 >= self.arena_size:
            raise ValueError("obstacles.random.radius_max is too large for the arena")
        return self

    def with_robots(self, n: int) -> Scenario:
        """The same scenario with ``n`` robots: the first fixed ones, then random ones."""
        if n < 1:
            raise ValueError("robots: need at least one robot")
        fixed = self.robots.fixed[:n]
        return self.model_copy(update={"robots": Robots(count=n - len(fixed), fixed=fixed)}).revalidate()

    def revalidate(self) -> Scenario:
        return Scenario.model_validate(self.model_dump())


class ScenarioError(ValueError):
    """A scenario file or name that cannot be used; the message names the field and the reason."""


def format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(root)"
        lines.append(f"{loc}: {e['msg']}")
    return "; ".join(lines)


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ScenarioError(f"{source}: not valid JSON ({e})") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(f"{source}: {format_validation_error(e)}") from None


def check_name(name: str) -> str:
    """Refuse names that could leave the scenario folder (separators, '..', odd characters)."""
    if not NAME_PATTERN.match(name):
        raise ScenarioError(f"scenario name {name!r}: use 1-64 letters, digits, '_' or '-'")
    return name


def load_scenario(name_or_path: str | os.PathLike, directory: Path | None = None) -> Scenario:
    """Load a scenario from a file path (``*.json``, or any existing file) or by name: a shipped
    scenario (``paper_default``), else ``NAME.json`` in ``directory`` (default: the current
    workspace's ``scenarios/``, see :mod:`hamron.workspace`)."""
    p = Path(name_or_path)
    if p.suffix == ".json" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"{p}: no such scenario file")
        return parse_scenario(p.read_text(), str(p))
    name = check_name(str(name_or_path))
    entries = scenario_entries(Workspace.at().scenarios if directory is None else directory)
    if name not in entries:
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(entries) or 'none'})")
    path = entries[name].path
    return parse_scenario(path.read_text(), str(path))


def list_scenarios(directory: Path | None = None) -> list[str]:
    """Names :func:`load_scenario` finds: the shipped ones, then those in ``directory``."""
    return list(scenario_entries(Workspace.at().scenarios if directory is None else directory))


def save_scenario(scenario: Scenario, directory: Path, name: str | None = None) -> Path:
    """Write ``directory/NAME.json`` atomically (temporary file, then rename)."""
    name = check_name(name or scenario.name)
    directory.mkdir(parents=True, exist_ok=True)
    text = scenario.model_copy(update={"name": name}).model_dump_json(indent=2, exclude_defaults=True)
    path = directory / f"{name}.json"
    atomic_write_text(path, text + "\n")
    return path
