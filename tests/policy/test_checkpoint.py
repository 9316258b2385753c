"""Checkpoint files: only tensors and plain data go in, nothing is unpickled coming out (a file
whose pickle would run code is refused without running it), numpy arrays come back bit for bit,
damaged and foreign files say why on one line, and a failed write leaves the previous file."""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hamron.policy.checkpoint import (
    FORMAT_VERSION,
    NDARRAY_TAG,
    CheckpointError,
    CheckpointWriteError,
    checkpoint_problem,
    from_safe,
    read_checkpoint,
    save_checkpoint,
    to_safe,
)
from hamron.policy.hamron_net import HamronNet, HamronNetConfig
from hamron.sim.config import SimConfig
from hamron.train.config import TrainConfig

torch.set_num_threads(1)


class WritesAMarker:
    """Unpickling this calls ``open(marker, "w")``: the marker file appears if it ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def small_net() -> HamronNet:
    torch.manual_seed(0)
    sim = SimConfig()
    return HamronNet(HamronNetConfig.from_sim(sim, lidar_features=8, state_hidden=8, state_features=8, node_embed=4, keep_hidden=4, gru_hidden=8, head_hidden=8))


def policy_payload() -> dict:
    net = small_net()
    return {"net_config": net.cfg.model_dump(), "scenario": {}, "train_config": {}, "model": net.state_dict()}


def test_a_pickle_that_would_run_code_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.pt"
    torch.save({"format_version": FORMAT_VERSION, "kind": "hamron", **policy_payload(), "extra": WritesAMarker(marker)}, path)
    with pytest.raises(CheckpointError, match=r"refused: it holds Python objects .*\(io\.open\)") as err:
        read_checkpoint(path)
    assert "\n" not in str(err.value) and "hamron checkpoint convert" in str(err.value)
    assert checkpoint_problem(path) == str(err.value)
    assert not marker.exists()
    # The file is what it claims: the unsafe loader would have run it.
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_legacy_torch_pickle_with_code_is_refused_too(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "legacy.pt"
    torch.save({"kind": "hamron", "x": WritesAMarker(marker)}, path, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        read_checkpoint(path)
    assert not marker.exists()


def test_written_checkpoints_load_with_the_safe_loader(tmp_path):
    path = tmp_path / "p.pt"
    save_checkpoint(path, {**policy_payload(), "arrays": {"a": np.arange(6.0).reshape(2, 3)}})
    raw = torch.load(path, weights_only=True)  # would raise on any object other than tensors and plain data
    assert raw["format_version"] == FORMAT_VERSION and NDARRAY_TAG in raw["arrays"]["a"]
    back = read_checkpoint(path)
    np.testing.assert_array_equal(back["arrays"]["a"], np.arange(6.0).reshape(2, 3))
    assert back["model"].keys() == small_net().state_dict().keys()
    assert checkpoint_problem(path) is None


def test_objects_other_than_plain_data_are_refused_at_save(tmp_path):
    with pytest.raises(TypeError, match=r"checkpoint\.train_config: a hamron\.train\.config\.TrainConfig is not plain data"):
        save_checkpoint(tmp_path / "p.pt", {**policy_payload(), "train_config": TrainConfig()})
    with pytest.raises(TypeError, match=r"checkpoint\.x\[1\]: a numpy\.float64"):
        save_checkpoint(tmp_path / "p.pt", {"x": [1.0, np.float64(2.0)]})
    with pytest.raises(TypeError, match="dtype object"):
        save_checkpoint(tmp_path / "p.pt", {"x": np.array([None, 1], dtype=object)})
    assert not list(tmp_path.iterdir())


DTYPES = st.sampled_from(["<f8", "<f4", ">f8", "<i8", "<i4", "|i1", "|u1", "<u2", "<u4", "<u8", "|b1", "<f2", "<c16"])


@settings(max_examples=60, deadline=None)
@given(a=DTYPES.flatmap(lambda dt: hnp.arrays(np.dtype(dt), hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=4))), transpose=st.booleans())
def test_numpy_arrays_come_back_bit_for_bit_with_their_dtype(a, transpose):
    if transpose:
        a = a.T  # not C-contiguous
    back = from_safe(to_safe({"nested": [(a,)]}))["nested"][0][0]
    assert isinstance(back, np.ndarray) and back.dtype == a.dtype and back.shape == a.shape
    assert back.tobytes() == np.ascontiguousarray(a).tobytes()  # NaN payloads and signed zeros too
    assert back.flags.writeable and back.flags.c_contiguous


def test_containers_without_arrays_pass_through_unchanged():
    sd = small_net().state_dict()  # an OrderedDict with torch's _metadata
    assert to_safe(sd) is sd and from_safe(sd) is sd
    plain = {"a": [1, 2.5, None, True, "x"], 3: (1, 2)}
    assert to_safe(plain) is plain


def test_truncated_empty_and_foreign_files_say_why_on_one_line(tmp_path):
    good = tmp_path / "good.pt"
    save_checkpoint(good, policy_payload())
    raw = good.read_bytes()
    cases = {
        "truncated.pt": (raw[: len(raw) // 2], "not a readable checkpoint"),
        "empty.pt": (b"", "not a readable checkpoint"),
        "text.pt": (b"hello, not a checkpoint\n", "not a readable checkpoint"),
    }
    for name, (content, _) in cases.items():
        (tmp_path / name).write_bytes(content)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    cases["foreign.pt"] = (None, "not a hamron checkpoint")
    torch.save({"kind": "hamron", "format_version": FORMAT_VERSION, "model": {}}, tmp_path / "no_config.pt")
    cases["no_config.pt"] = (None, "not a policy checkpoint \\(no 'net_config'\\)")
    for name, (_, message) in cases.items():
        problem = checkpoint_problem(tmp_path / name)
        assert problem is not None and "\n" not in problem, name
        assert problem.startswith(str(tmp_path / name)), problem
        assert re.search(message, problem), problem


def test_a_failed_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "run" / "checkpoint.pt"
    save_checkpoint(path, {**policy_payload(), "progress": {"update": 1}})
    before = path.read_bytes()
    real_save = torch.save

    def disk_full(obj, f, *a, **kw):
        real_save(obj, f, *a, **kw)
        with open(f, "r+b") as fh:  # half the file got out before the disk filled
            fh.truncate(os.path.getsize(f) // 2)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(CheckpointWriteError, match=f"cannot write {path}: No space left on device"):
        save_checkpoint(path, {**policy_payload(), "progress": {"update": 2}})
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == ["checkpoint.pt"]  # no temporary left
    assert read_checkpoint(path)["progress"] == {"update": 1}


def test_a_checkpoint_that_does_not_fit_the_network_is_reported(tmp_path):
    data = policy_payload()
    data["model"] = {k: v[..., :1] if v.dim() else v for k, v in data["model"].items()}
    save_checkpoint(tmp_path / "p.pt", data)
    assert "weights do not match the network config" in checkpoint_problem(tmp_path / "p.pt")
    save_checkpoint(tmp_path / "q.pt", {**policy_payload(), "net_config": {"num_rays": "many"}})
    assert "not a usable policy checkpoint" in checkpoint_problem(tmp_path / "q.pt")
