"""Checkpoint files: weights plus the resolved configuration, with a format version.

A checkpoint is one ``torch.save`` dict:

- ``format_version`` (int), ``kind`` ("hamron");
- ``net_config`` (HamronNetConfig fields), ``scenario`` (the resolved scenario, with its
  simulator settings), ``train_config`` (TrainConfig fields);
- ``model`` (the network's state dict);
- training runs add ``optimizer``, ``progress``, ``rng`` and the environment state, so that a
  run resumes exactly; a *policy export* (what ``checkpoints/`` holds) drops them.

Files are written to a temporary name in the same folder and renamed into place, so a crash
never leaves half a checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from hamron.files import atomic_write
from hamron.policy.hamron_net import HamronNet, HamronNetConfig, HamronPolicy
from hamron.sim.config import SimConfig
from hamron.workspace import POLICY_FILE  # a policy export inside a checkpoint folder

FORMAT_VERSION = 1
TRAINING_FILE = "checkpoint.pt"  # the full training state inside a run folder


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here; the message says why."""


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    data = {"format_version": FORMAT_VERSION, "kind": "hamron", **payload}
    atomic_write(path, lambda tmp: torch.save(data, tmp))


def resolve_path(path: Path) -> Path:
    """A checkpoint file, or a folder holding ``policy.pt`` (preferred) or ``checkpoint.pt``."""
    path = Path(path)
    if path.is_dir():
        for name in (POLICY_FILE, TRAINING_FILE):
            if (path / name).is_file():
                return path / name
        raise CheckpointError(f"{path}: folder holds neither {POLICY_FILE} nor {TRAINING_FILE}")
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    path = resolve_path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # corrupt or not a torch file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict) or data.get("kind") != "hamron":
        raise CheckpointError(f"{path}: not a hamron checkpoint")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {version}, this hamron reads version {FORMAT_VERSION}")
    return data


def build_net(data: dict[str, Any], path: Path | str = "checkpoint") -> HamronNet:
    net = HamronNet(HamronNetConfig.model_validate(data["net_config"]))
    try:
        net.load_state_dict(data["model"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not match the network config: {e}") from None
    return net


def check_compatible(net_config: HamronNetConfig, sim: SimConfig, path: Path | str) -> None:
    """The scenario must give observations of the shapes the network was trained on."""
    from hamron.sim.observation import node_dim

    if net_config.num_rays != sim.lidar.num_rays:
        raise CheckpointError(
            f"{path}: the network takes {net_config.num_rays} LiDAR rays, the scenario gives {sim.lidar.num_rays}"
        )
    if net_config.node_dim != node_dim(sim.detection.horizon):
        raise CheckpointError(
            f"{path}: the network takes node features of width {net_config.node_dim}, the scenario gives"
            f" {node_dim(sim.detection.horizon)} (detection.horizon {sim.detection.horizon})"
        )


def load_checkpoint_policy(path: Path, sim: SimConfig, device: str = "cpu", deterministic: bool = True) -> HamronPolicy:
    """A ready-to-act :class:`HamronPolicy` from a checkpoint file or folder."""
    data = read_checkpoint(path)
    net = build_net(data, path)
    check_compatible(net.cfg, sim, path)
    policy = HamronPolicy(sim, net, deterministic=deterministic, device=device)
    policy.name = f"hamron:{Path(path).name}"
    return policy
