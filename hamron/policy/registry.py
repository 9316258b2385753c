"""Find a policy by name (a non-learned baseline) or by checkpoint path (a learned policy)."""

from __future__ import annotations

from pathlib import Path

from hamron.policy.base import Policy
from hamron.sim.config import SimConfig


def load_policy(spec: str, sim: SimConfig, device: str = "cpu", deterministic: bool = True) -> Policy:
    """``spec``: 'straight', 'social_force', 'orca', or the path of a checkpoint file/folder."""
    from hamron.policy.baselines import BASELINE_NAMES, make_baseline

    if spec in BASELINE_NAMES:
        return make_baseline(spec, sim)
    path = Path(spec)
    if path.exists():
        from hamron.policy.checkpoint import load_checkpoint_policy

        return load_checkpoint_policy(path, sim, device=device, deterministic=deterministic)
    raise ValueError(f"policy {spec!r}: not one of {', '.join(BASELINE_NAMES)} and no such checkpoint path")
