"""Find a policy: a non-learned baseline by name, a checkpoint by name (shipped, or in a
workspace's ``checkpoints/``) or by path."""

from __future__ import annotations

from pathlib import Path

from hamron.policy.base import Policy
from hamron.sim.config import SimConfig
from hamron.workspace import Workspace, checkpoint_entries


def load_policy(
    spec: str, sim: SimConfig, device: str = "cpu", deterministic: bool = True, checkpoints: Path | None = None
) -> Policy:
    """``spec``: 'straight', 'social_force', 'orca', a checkpoint name (``hamron_paper_default_3r``:
    the shipped checkpoints, then those in ``checkpoints``, default the current workspace's
    ``checkpoints/``) or the path of a checkpoint file or folder."""
    from hamron.policy.baselines import BASELINE_NAMES, make_baseline

    if spec in BASELINE_NAMES:
        return make_baseline(spec, sim)
    path = checkpoint_path(spec, checkpoints, also_known=BASELINE_NAMES)
    from hamron.policy.checkpoint import load_checkpoint_policy

    return load_checkpoint_policy(path, sim, device=device, deterministic=deterministic)


def checkpoint_path(spec: str, checkpoints: Path | None = None, also_known: tuple[str, ...] = ()) -> Path:
    """The checkpoint ``spec`` names: a path, or a checkpoint name (the shipped ones, then those
    in ``checkpoints``, default the current workspace's ``checkpoints/``)."""
    path = Path(spec)
    if path.exists():
        return path
    entries = checkpoint_entries(Workspace.at().checkpoints if checkpoints is None else checkpoints)
    if spec not in entries:
        known = ", ".join([*also_known, *entries])
        raise ValueError(f"policy {spec!r}: not a policy name ({known}) and no such checkpoint path")
    return entries[spec].path
