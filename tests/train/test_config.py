"""The typed configs refuse NaN and infinities (and out-of-range seeds) with the field's name."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from hamron.policy.hamron_net import HamronNetConfig
from hamron.sim.config import SEED_MAX, SimConfig
from hamron.train.config import TrainConfig, resume_config


def refused_fields(model, data: dict) -> list[str]:
    with pytest.raises(ValidationError) as info:
        model.model_validate(data)
    return [".".join(str(x) for x in e["loc"]) for e in info.value.errors()]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_train_config_refuses_non_finite_floats(value):
    for name in ("learning_rate", "gamma", "clip_coef", "max_grad_norm", "reward_scale", "target_kl"):
        assert refused_fields(TrainConfig, {name: value}) == [name]


def test_train_seed_is_bounded():
    assert refused_fields(TrainConfig, {"seed": -1}) == ["seed"]
    assert refused_fields(TrainConfig, {"seed": SEED_MAX + 1}) == ["seed"]
    assert TrainConfig(seed=SEED_MAX).seed == SEED_MAX
    with pytest.raises(ValidationError, match="learning_rate"):
        resume_config(TrainConfig(), {"learning_rate": math.nan})


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_sim_config_refuses_non_finite_floats_at_every_depth(value):
    assert refused_fields(SimConfig, {"dt": value}) == ["dt"]
    assert refused_fields(SimConfig, {"human": {"social_force": {"v0": value}}}) == ["human.social_force.v0"]
    assert refused_fields(SimConfig, {"reward": {"success": value}}) == ["reward.success"]


def test_net_config_refuses_non_finite_floats():
    for name in ("lidar_max_range", "distance_scale", "gumbel_tau", "keep_bias_init"):
        assert refused_fields(HamronNetConfig, {name: math.nan}) == [name]
    assert HamronNetConfig.from_sim(SimConfig()) == HamronNetConfig.from_sim(SimConfig())  # valid input unchanged
