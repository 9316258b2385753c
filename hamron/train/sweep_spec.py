"""A sweep's spec file (``hamron sweep SPEC``): which training runs make it up.

A spec names a run-name prefix, the settings every run shares (``base``), named configurations
that override some of them (``configs``), optionally a ``grid`` of values to try (field -> list,
every combination, named from the values) and the ``seeds``. Each (configuration, seed) is one
ordinary run folder ``RUNS/{name}_{config}_s{seed}``. Every setting is a :class:`TrainConfig`
field, validated as TrainConfig validates it (nothing here knows what a field means), so an
unknown or misspelt field, a wrong type or a combination TrainConfig refuses is an error that
names the file and the field. TOML (stdlib ``tomllib``) or JSON::

    name = "table1"
    seeds = [0, 1, 2]
    [base]
    scenario = "paper_default"
    total_steps = 10_000_000
    [configs.hamron_1r]
    robots = 1
    num_envs = 192
"""

from __future__ import annotations

import argparse
import itertools
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hamron.sim.config import SEED_MAX
from hamron.sim.scenario import NAME_PATTERN
from hamron.train.cli import check_run_dir, option_text
from hamron.train.config import TrainConfig

NO_CONFIG = "base"  # the configuration's name when a spec has no ``configs`` (a grid over the base)


class SweepSpecError(ValueError):
    """A spec that cannot be read or is not valid; the message names the file and the field."""


class SweepSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="Run-name prefix: run folders are RUNS/{name}_{config}_s{seed}.")
    base: dict[str, Any] = Field(default_factory=dict, description="TrainConfig fields every run shares.")
    configs: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="Named configurations: TrainConfig fields over the base."
    )
    grid: dict[str, list[Any]] | None = Field(
        None,
        description="TrainConfig field -> values: every combination, over each configuration (or over the base), named from the values.",
    )
    seeds: list[int] = Field(min_length=1, description="Training seeds; each configuration runs once per seed.")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if not NAME_PATTERN.match(v):
            raise ValueError(f"{v!r}: use 1-64 letters, digits, '_' or '-'")
        return v

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, v: list[int]) -> list[int]:
        bad = [s for s in v if not 0 <= s <= SEED_MAX]
        if bad:
            raise ValueError(f"{bad[0]} is not a seed (0 to {SEED_MAX})")
        if len(set(v)) != len(v):
            raise ValueError(f"{v}: a seed is listed twice")
        return v

    @model_validator(mode="after")
    def _valid_settings(self) -> SweepSpec:
        if not self.configs and not self.grid:
            raise ValueError("configs: give named configurations, a grid, or both")
        for where, fields in [
            ("base", self.base),
            *((f"configs.{n}", c) for n, c in self.configs.items()),
            ("grid", self.grid or {}),
        ]:
            if "seed" in fields:
                raise ValueError(f"{where}.seed: the seeds come from `seeds`")
        for n in self.configs:
            if not NAME_PATTERN.match(n):
                raise ValueError(f"configs.{n}: a configuration name is 1-64 letters, digits, '_' or '-'")
        for field, values in (self.grid or {}).items():
            if not values:
                raise ValueError(f"grid.{field}: give at least one value")
            for n, c in self.configs.items():
                if field in c:
                    raise ValueError(f"grid.{field}: configs.{n} sets it too; set it in one place")
        _validated("base", self.base | {"seed": self.seeds[0]})
        self._expand()  # every configuration valid, every run name a plain name
        return self

    def configurations(self) -> dict[str, tuple[str, str, dict[str, Any]]]:
        """Every configuration by name: where the spec sets it and which grid point it is (for
        messages), and its TrainConfig fields (the base, then its overrides, then its grid point)."""
        named = {n: (f"configs.{n}", c) for n, c in self.configs.items()} or {NO_CONFIG: ("base", {})}
        if not self.grid:
            return {n: (where, "", self.base | c) for n, (where, c) in named.items()}
        out: dict[str, tuple[str, str, dict[str, Any]]] = {}
        fields = list(self.grid)
        for point in itertools.product(*(self.grid[f] for f in fields)):
            values = dict(zip(fields, point, strict=True))
            label = "_".join(f"{f}-{_value_name(f, v)}" for f, v in values.items())
            note = f" (grid point {', '.join(f'{f} = {v!r}' for f, v in values.items())})"
            for n, (where, c) in named.items():
                name = label if not self.configs else f"{n}_{label}"
                if name in out:
                    raise SweepSpecError(f"grid: two points are both named {name!r}; their values name alike")
                out[name] = (where, note, self.base | c | values)
        return out

    def _expand(self) -> list[tuple[str, int, TrainConfig]]:
        """(configuration name, seed, its TrainConfig) of every run; SweepSpecError for a
        configuration TrainConfig refuses, a setting ``hamron train`` cannot be given, or a run
        name that breaks the run-name rule."""
        out = []
        # Seed by seed, every configuration within each: the first seed of every configuration
        # is trained first, so a partial sweep already compares them all.
        configurations = self.configurations()
        for seed in self.seeds:
            for config_name, (where, note, fields) in configurations.items():
                cfg = _validated(where, fields | {"seed": seed}, note)
                train_args(cfg, where, note)  # every setting must be one hamron train takes
                name = run_name(self.name, config_name, seed)
                try:
                    check_run_dir(name)
                except argparse.ArgumentTypeError as e:
                    raise SweepSpecError(f"{where}: {e}{note}") from None
                out.append((config_name, seed, cfg))
        return out

    def runs(self, runs_dir: Path | str) -> list[SweepRun]:
        """The sweep's runs in ``runs_dir``, seed by seed, configuration by configuration."""
        out = []
        for config_name, seed, cfg in self._expand():
            name = run_name(self.name, config_name, seed)
            try:
                run_dir = check_run_dir(str(Path(runs_dir) / name))
            except argparse.ArgumentTypeError as e:
                raise SweepSpecError(f"--runs {runs_dir}: {e}") from None
            out.append(SweepRun(name=name, config_name=config_name, seed=seed, run_dir=run_dir, config=cfg))
        return out


def run_name(prefix: str, config_name: str, seed: int) -> str:
    """A sweep run's folder name: '{prefix}_{config}_s{seed}'."""
    return f"{prefix}_{config_name}_s{seed}"


@dataclass(frozen=True)
class SweepRun:
    """One training run of a sweep: its folder and its whole TrainConfig."""

    name: str
    config_name: str
    seed: int
    run_dir: Path
    config: TrainConfig

    @property
    def cpus(self) -> int:
        """The CPUs the run asks for: its processes times their threads."""
        return self.config.workers * self.config.threads

    @property
    def gpus(self) -> int:
        """One GPU for a run on 'cuda' (its processes share it), none otherwise."""
        return 1 if self.config.device.startswith("cuda") else 0

    def train_args(self, resume: bool) -> list[str]:
        """The ``hamron train`` arguments of this run: every setting spelled out (a fresh run
        takes them; a resumed one repeats them, so the spec's step budget, checkpoint interval and
        other changeable settings apply and any other difference is refused)."""
        return [
            "--run",
            str(self.run_dir),
            *(["--resume"] if resume else []),
            *train_args(self.config),
            "--no-progress",
        ]


def train_args(cfg: TrainConfig, where: str = "", note: str = "") -> list[str]:
    """``cfg`` as ``hamron train`` options ('--seed', '1', '--no-anneal-lr', ...), every field that
    has a value. A None that is not the field's default cannot be written as an option: refused."""
    args: list[str] = []
    for name, field in TrainConfig.model_fields.items():
        value = getattr(cfg, name)
        if name == "scenario" and cfg.scenario_mix is not None:
            continue  # the mixture replaces it (hamron train refuses both)
        if value is None:
            if field.default is not None:
                raise SweepSpecError(
                    f"{where}.{name}: null cannot be given to hamron train (its default is {field.default!r}); give a value{note}"
                )
            continue
        if not isinstance(value, bool | int | float | str | dict):
            raise SweepSpecError(f"{where}.{name}: {value!r} cannot be given to hamron train as an option{note}")
        args += option_text(name, value).split(" ", 1)
    return args


def load_sweep_spec(path: Path | str) -> SweepSpec:
    """Read and validate a spec file (``.toml`` or ``.json``); SweepSpecError says what is wrong."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SweepSpecError(f"{path}: cannot read the sweep spec ({e.strerror or e})") from None
    try:
        if path.suffix == ".toml":
            raw = tomllib.loads(text)
        elif path.suffix == ".json":
            raw = json.loads(text)
        else:
            raise SweepSpecError(f"{path}: a sweep spec is a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise SweepSpecError(f"{path}: not valid {path.suffix[1:].upper()}: {e}") from None
    try:
        return SweepSpec.model_validate(raw)
    except ValidationError as e:
        raise SweepSpecError(f"{path}: {describe(e)}") from None


def _validated(where: str, fields: dict[str, Any], note: str = "") -> TrainConfig:
    try:
        return TrainConfig.model_validate(fields)
    except ValidationError as e:
        raise SweepSpecError(describe(e, prefix=where) + note) from None


def describe(err: ValidationError, prefix: str = "") -> str:
    """A pydantic error as 'field.path: message; ...'; ``prefix`` is where the validated fields
    sit in the spec (a TrainConfig error in 'configs.hamron_3r' reads 'configs.hamron_3r.num_envs: ...')."""
    parts = []
    for e in err.errors():
        path = ".".join(p for p in (prefix, *(str(x) for x in e["loc"])) if p)
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{path}: {msg}" if path else msg)
    return "; ".join(parts)


def _value_name(field: str, v: Any) -> str:
    """How a grid value appears in a run name: 8e-4 -> '0p0008', True -> 'true', 'both' -> 'both'."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return str(v).replace(".", "p").replace("+", "")
    if isinstance(v, str) and NAME_PATTERN.match(v):
        return v
    raise SweepSpecError(
        f"grid.{field}: {v!r} cannot be part of a run name (letters, digits, '_', '-' and numbers only)"
    )
