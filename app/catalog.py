"""What the sandbox can offer: scenarios (``scenarios/*.json``), checkpoints
(``checkpoints/NAME/policy.pt``), recordings (``*.rrd`` under ``runs/`` and ``checkpoints/``) and
the policies a robot can run, with the choice of the best shipped policy."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from hamron.policy.baselines import BASELINE_NAMES
from hamron.policy.checkpoint import POLICY_FILE
from hamron.sim.scenario import SCENARIO_DIR, ScenarioError, check_name, list_scenarios, load_scenario

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT_DIR = REPO / "checkpoints"
RUNS_DIR = REPO / "runs"
DEFAULT_SCENARIO = "paper_default"
FALLBACK_POLICY = "orca"


def shipped_scenarios() -> frozenset[str]:
    """Names of the scenarios that come with hamron (its own ``scenarios/`` folder)."""
    return frozenset(list_scenarios(SCENARIO_DIR))


@dataclass
class Catalog:
    """Folders the sandbox reads and writes; ``shipped`` names need confirming to overwrite."""

    scenario_dir: Path = SCENARIO_DIR
    checkpoint_dir: Path = CHECKPOINT_DIR
    runs_dir: Path = RUNS_DIR
    shipped: frozenset[str] = field(default_factory=shipped_scenarios)

    # ---------------------------------------------------------------- scenarios
    def scenario_names(self) -> list[str]:
        return list_scenarios(self.scenario_dir) if self.scenario_dir.is_dir() else []

    def scenario_path(self, name: str) -> Path:
        return self.scenario_dir / f"{check_name(name)}.json"

    def scenarios(self) -> list[dict]:
        out = []
        for name in self.scenario_names():
            entry: dict = {"name": name, "shipped": name in self.shipped}
            try:
                sc = load_scenario(name, self.scenario_dir)
                entry |= {
                    "description": sc.description,
                    "robots": sc.num_robots,
                    "humans": sc.num_humans,
                    "obstacles": sc.num_obstacles,
                    "walls": len(sc.walls),
                    "valid": True,
                }
            except ScenarioError as e:
                entry |= {"valid": False, "error": str(e)}
            out.append(entry)
        return out

    # -------------------------------------------------------------- checkpoints
    def checkpoint_paths(self) -> dict[str, Path]:
        """Checkpoint folders holding a policy export: name -> ``.../NAME/policy.pt``."""
        if not self.checkpoint_dir.is_dir():
            return {}
        return {p.parent.name: p for p in sorted(self.checkpoint_dir.glob(f"*/{POLICY_FILE}")) if p.is_file()}

    def checkpoints(self) -> list[dict]:
        out = []
        for name, p in self.checkpoint_paths().items():
            st = p.stat()
            out.append({"name": name, "path": str(p), "size_bytes": st.st_size, "modified": st.st_mtime, "learned": True})
        return out

    def best_checkpoint(self) -> str | None:
        """The checkpoint the sandbox opens with: a folder named ``hamron*`` first (the newest
        if several), else the newest checkpoint; None when there is none."""
        paths = self.checkpoint_paths()
        if not paths:
            return None
        hamron = [n for n in paths if n.lower().startswith("hamron")]
        pool = hamron or list(paths)
        return max(pool, key=lambda n: (paths[n].stat().st_mtime, n))

    def policy_names(self) -> list[str]:
        """Every policy a robot can run: the non-learned baselines, then the checkpoints."""
        return [*BASELINE_NAMES, *(n for n in self.checkpoint_paths() if n not in BASELINE_NAMES)]

    def resolve_policy(self, spec: str) -> tuple[str, str]:
        """``spec`` (a baseline name or a checkpoint name) -> (name, what ``load_policy`` takes).

        Only checkpoints inside ``checkpoint_dir`` are offered: a checkpoint is a pickle, and
        loading one runs code, so the API never loads a path it is given.
        """
        if spec in BASELINE_NAMES:
            return spec, spec
        paths = self.checkpoint_paths()
        name = spec.removeprefix("checkpoints/").removesuffix(f"/{POLICY_FILE}").strip("/")
        if name in paths:
            return name, str(paths[name])
        raise KeyError(f"unknown policy {spec!r}; known: {', '.join(self.policy_names())}")

    # --------------------------------------------------------------- recordings
    def recordings(self) -> list[dict]:
        out = []
        for root in (self.runs_dir, self.checkpoint_dir):
            if not root.is_dir():
                continue
            for p in sorted(root.rglob("*.rrd")):
                if ".part-" in p.name:
                    continue
                st = p.stat()
                out.append({"name": str(p.relative_to(root.parent)), "path": str(p), "size_bytes": st.st_size, "modified": st.st_mtime})
        return out


def finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)
