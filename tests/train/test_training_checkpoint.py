"""The training state (``checkpoint.pt``: weights, optimiser, RNGs, environments, carried
observation) is stored as tensors and plain data and comes back exactly as it was saved."""

from __future__ import annotations

import numpy as np
import torch

from hamron.policy.checkpoint import TRAINING_FILE, read_checkpoint
from hamron.train.ppo import Trainer
from tests.train.test_ppo import tiny_config, tiny_scenario


def assert_same(a, b, where: str = "checkpoint") -> None:
    """Equal bit for bit: same container types and keys, arrays of one dtype and shape and the
    same bytes, tensors alike."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, torch.Tensor):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert a.numpy().tobytes() == b.numpy().tobytes(), where
    else:
        assert a == b or (a != a and b != b), where  # NaN equals NaN here


def without_clocks(data: dict) -> dict:
    """A training state less its clocks (the run's elapsed time moves between two reads)."""
    return {**data, "progress": {k: v for k, v in data["progress"].items() if k not in ("wall_time", "elapsed_s")}}


def test_training_checkpoint_round_trip(tmp_path):
    t = Trainer(tiny_config(), tmp_path / "r", scenario=tiny_scenario())
    t.train(progress=False, stop_after=1)
    saved = t.payload(full=True)
    path = t.save()
    assert path == tmp_path / "r" / TRAINING_FILE
    raw = torch.load(path, weights_only=True)  # only tensors and plain data inside
    assert raw["format_version"] == 2
    back = read_checkpoint(path)
    assert_same(without_clocks(saved), without_clocks({k: v for k, v in back.items() if k not in ("format_version", "kind")}))
    # The pieces that are numpy in memory are numpy again, with their dtypes.
    assert back["env"]["state"]["robot_active"].dtype == np.bool_
    assert back["env"]["state"]["t"].dtype == np.int64
    assert back["carry"]["obs"]["lidar"].dtype == np.float32
    assert isinstance(back["rng"]["shuffle"]["state"]["state"], int)  # a 128-bit PCG64 state


def test_a_restored_trainer_saves_the_same_state(tmp_path):
    t = Trainer(tiny_config(), tmp_path / "r", scenario=tiny_scenario())
    t.train(progress=False, stop_after=1)
    first = read_checkpoint(t.save())
    u = Trainer.from_checkpoint(tmp_path / "r")
    second = u.payload(full=True)
    keep = {k: v for k, v in first.items() if k not in ("format_version", "kind")}
    assert_same(without_clocks(keep), without_clocks(second))
    assert second["progress"]["wall_time"] == keep["progress"]["wall_time"]
