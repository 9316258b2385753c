"""The policy architectures a run can train (``TrainConfig.arch``) and a checkpoint can hold.

Every network has the interface of :class:`~hamron.policy.hamron_net.HamronNet`: a config
``cfg`` (a pydantic model with ``from_sim``), ``forward`` (one step), ``forward_sequence`` (the
update's unroll), ``initial_state`` and ``num_parameters``, and returns a
:class:`~hamron.policy.layers.NetOutput`. A checkpoint stores the architecture's name beside the
config (``arch``; files written before there was a choice hold HAMRON).
"""

from __future__ import annotations

from typing import Any, get_args

from pydantic import BaseModel
from torch import nn

from hamron.policy.base import Arch
from hamron.policy.hamron_net import HamronNet, HamronNetConfig
from hamron.policy.height import HeightConfig, HeightNet
from hamron.policy.lidar_nav import LidarNavConfig, LidarNavNet
from hamron.sim.config import SimConfig

ARCHITECTURES: tuple[str, ...] = get_args(Arch)
DEFAULT_ARCH = "hamron"  # what a checkpoint without an ``arch`` entry holds

_CLASSES: dict[str, tuple[type[BaseModel], type[nn.Module]]] = {
    "hamron": (HamronNetConfig, HamronNet),
    "lidar_nav": (LidarNavConfig, LidarNavNet),
    "height": (HeightConfig, HeightNet),
}


def check_arch(arch: str) -> str:
    if arch not in _CLASSES:
        raise ValueError(f"arch {arch!r}: use one of {', '.join(ARCHITECTURES)}")
    return arch


def network_config(arch: str, sim: SimConfig, **overrides) -> BaseModel:
    """The default config of ``arch``'s network for a simulator (input widths and scales)."""
    return _CLASSES[check_arch(arch)][0].from_sim(sim, **overrides)


def parse_network_config(arch: str, data: dict[str, Any]) -> BaseModel:
    """``arch``'s network config from its stored fields (pydantic ValidationError if they do not fit)."""
    return _CLASSES[check_arch(arch)][0].model_validate(data)


def architecture_of(config: BaseModel) -> str:
    """The architecture whose network a config builds."""
    for name, (config_class, _) in _CLASSES.items():
        if type(config) is config_class:
            return name
    raise TypeError(f"{type(config).__name__} is not a policy network config")


def build_network(config: BaseModel) -> nn.Module:
    """A freshly initialised network of the config's architecture."""
    return _CLASSES[architecture_of(config)][1](config)
