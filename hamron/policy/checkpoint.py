"""Checkpoint files: weights plus the resolved configuration, with a format version.

A checkpoint is one ``torch.save`` dict:

- ``format_version`` (int), ``kind`` ("hamron");
- ``arch`` (the network's architecture, :mod:`hamron.policy.networks`; absent in files written
  before there was a choice, which hold HAMRON), ``net_config`` (that architecture's config
  fields), ``scenario`` (the resolved scenario, with its simulator settings), ``train_config`` (TrainConfig fields);
- ``model`` (the network's state dict);
- training runs add ``optimizer``, ``progress``, ``rng`` and the environment state (``env``), so
  that a run resumes exactly; a *policy export* (what ``checkpoints/`` holds) drops them.

Safe to open from anywhere (format 2): a file holds only tensors and plain data (dicts, lists,
tuples, str, int, float, bool, None) and is read with ``torch.load(weights_only=True)``, which
refuses any other Python object instead of unpickling it (unpickling can run code). Configs are
stored as plain data; a numpy array is stored as ``{"__ndarray__": its bytes as a uint8 tensor,
"dtype": ..., "shape": [...]}`` and comes back bit for bit, with its dtype. Format 1 files
(older hamron) pickled numpy arrays: they are refused with a message naming
``hamron checkpoint convert``, the one place that unpickles such a file (:func:`convert_checkpoint`).

Files are written to a temporary name in the same folder and renamed into place, so a crash
never leaves half a checkpoint; a write that fails (disk full, read-only folder) raises
:class:`CheckpointWriteError` and leaves the previous file as it was.
"""

from __future__ import annotations

import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hamron.files import atomic_write
from hamron.policy.learned import LearnedPolicy
from hamron.policy.networks import DEFAULT_ARCH, build_network, parse_network_config
from hamron.sim.config import PlannerConfig, SimConfig
from hamron.workspace import POLICY_FILE, TRAINING_FILE  # re-exported: the files of checkpoint and run folders

FORMAT_VERSION = 2  # 2: safe (tensors and plain data only); 1: pickled numpy arrays
UNSAFE_FORMAT_VERSION = 1
NDARRAY_TAG = "__ndarray__"
PLAIN_SCALARS = (str, int, float, bool, type(None))


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here; the message (one line) says why."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written; the previous file at that path is intact."""


# ------------------------------------------------------------------- plain data
def to_safe(obj: Any, where: str = "checkpoint") -> Any:
    """``obj`` with every numpy array replaced by its tagged tensor form; containers without
    arrays are returned as they are (a state dict keeps its ``_metadata``). TypeError for any
    other kind of object, naming where it sits."""
    if isinstance(obj, torch.Tensor) or isinstance(obj, PLAIN_SCALARS) and not isinstance(obj, np.generic):
        return obj
    if isinstance(obj, np.ndarray):
        return _encode_array(obj, where)
    if type(obj) in (dict, OrderedDict):
        items = {k: to_safe(v, f"{where}.{k}") for k, v in obj.items()}
        bad = [k for k in items if not isinstance(k, (str, int))]
        if bad:
            raise TypeError(f"{where}: key {bad[0]!r} is not a str or int")
        return obj if all(items[k] is obj[k] for k in obj) else type(obj)(items)
    if type(obj) in (list, tuple):
        items = [to_safe(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return obj if all(a is b for a, b in zip(items, obj, strict=True)) else type(obj)(items)
    raise TypeError(f"{where}: a {type(obj).__module__}.{type(obj).__qualname__} is not plain data (store it as a dict, list or tensor)")


def from_safe(obj: Any) -> Any:
    """The inverse of :func:`to_safe`: tagged arrays back to numpy."""
    if type(obj) in (dict, OrderedDict):
        if NDARRAY_TAG in obj:
            return _decode_array(obj)
        items = {k: from_safe(v) for k, v in obj.items()}
        return obj if all(items[k] is obj[k] for k in obj) else type(obj)(items)
    if type(obj) in (list, tuple):
        items = [from_safe(v) for v in obj]
        return obj if all(a is b for a, b in zip(items, obj, strict=True)) else type(obj)(items)
    return obj


def _encode_array(a: np.ndarray, where: str) -> dict[str, Any]:
    if a.dtype.hasobject or a.dtype.fields is not None:
        raise TypeError(f"{where}: a numpy array of dtype {a.dtype} is not plain data")
    raw = np.ascontiguousarray(a).reshape(-1).view(np.uint8)  # [a.nbytes] the array's bytes
    return {NDARRAY_TAG: torch.from_numpy(raw.copy()), "dtype": a.dtype.str, "shape": list(a.shape)}


def _decode_array(d: dict[str, Any]) -> np.ndarray:
    raw = d[NDARRAY_TAG]
    if not isinstance(raw, torch.Tensor) or raw.dtype != torch.uint8:
        raise CheckpointError(f"a stored array is not a uint8 tensor ({type(raw).__name__})")
    return np.frombuffer(raw.numpy().tobytes(), dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()


# ------------------------------------------------------------------ writing
def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` (tensors, plain data, numpy arrays) in the safe format, atomically.
    CheckpointWriteError when the file system refuses; the previous file is then untouched."""
    data = to_safe({"format_version": FORMAT_VERSION, "kind": "hamron", **payload})
    try:
        atomic_write(path, lambda tmp: torch.save(data, tmp))
    except OSError as e:
        raise CheckpointWriteError(f"cannot write {path}: {e.strerror or e}") from e


# ------------------------------------------------------------------ reading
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


def convert_hint(path: Path) -> str:
    return f"if you trust the file, convert it with `hamron checkpoint convert {path}`"


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint's dict, numpy arrays restored. Never unpickles code: a file holding other
    Python objects is refused (CheckpointError), as is a corrupt, foreign or old one."""
    path = resolve_path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        unsafe = _unsafe_globals(path)
        if not unsafe:
            raise CheckpointError(f"{path}: not a readable checkpoint (not a torch file of tensors and plain data)") from None
        raise CheckpointError(
            f"{path}: refused: it holds Python objects that loading could run as code"
            f" ({', '.join(unsafe[:3])}{', ...' if len(unsafe) > 3 else ''}); a checkpoint written by an older"
            f" hamron (format {UNSAFE_FORMAT_VERSION}) is like that: {convert_hint(path)}"
        ) from None
    except Exception as e:  # truncated, corrupt or not a torch file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {first_line(e)})") from None
    if not isinstance(data, dict) or data.get("kind") != "hamron":
        raise CheckpointError(f"{path}: not a hamron checkpoint")
    version = data.get("format_version")
    if version == UNSAFE_FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version 1 (an older hamron), this hamron reads version {FORMAT_VERSION}; {convert_hint(path)}")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {version}, this hamron reads version {FORMAT_VERSION}")
    try:
        return from_safe(data)
    except (CheckpointError, KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: a stored array is damaged ({first_line(e)})") from None


def _unsafe_globals(path: Path) -> list[str]:
    """The Python objects (module.name) a torch zip file would unpickle; [] when it is no
    such file. Reads the pickle's opcodes only, runs nothing."""
    try:
        return torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:
        return []


def first_line(e: BaseException, limit: int = 200) -> str:
    """An exception's message on one line (torch's run over several paragraphs)."""
    text = str(e).strip().splitlines()
    line = text[0] if text else type(e).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def build_net(data: dict[str, Any], path: Path | str = "checkpoint") -> torch.nn.Module:
    """The network a checkpoint holds, of its architecture, with its weights."""
    try:
        net = build_network(parse_network_config(data.get("arch", DEFAULT_ARCH), data["net_config"]))
        net.load_state_dict(data["model"])
    except KeyError as e:
        raise CheckpointError(f"{path}: not a policy checkpoint (no {e.args[0]!r})") from None
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not match the network config: {first_line(e)}") from None
    except (TypeError, ValueError, AttributeError) as e:  # a config or weights of the wrong shape of data
        raise CheckpointError(f"{path}: not a usable policy checkpoint ({type(e).__name__}: {first_line(e)})") from None
    return net


def checkpoint_problem(path: Path) -> str | None:
    """Why the checkpoint at ``path`` cannot give a policy (one line), or None when it can."""
    try:
        build_net(read_checkpoint(path), path)
    except CheckpointError as e:
        return str(e)
    return None


def check_compatible(net_config, sim: SimConfig, path: Path | str) -> None:
    """The scenario must give observations of the shapes the network was trained on (the node
    width only for a network that reads nodes)."""
    from hamron.sim.observation import node_dim

    if net_config.num_rays != sim.lidar.num_rays:
        raise CheckpointError(
            f"{path}: the network takes {net_config.num_rays} LiDAR rays, the scenario gives {sim.lidar.num_rays}"
        )
    if hasattr(net_config, "node_dim") and net_config.node_dim != node_dim(sim.detection.horizon):
        raise CheckpointError(
            f"{path}: the network takes node features of width {net_config.node_dim}, the scenario gives"
            f" {node_dim(sim.detection.horizon)} (detection.horizon {sim.detection.horizon})"
        )


def load_checkpoint_policy(path: Path, sim: SimConfig, device: str = "cpu", deterministic: bool = True) -> LearnedPolicy:
    """A ready-to-act :class:`LearnedPolicy` from a checkpoint file or folder, of whatever
    architecture it holds."""
    data = read_checkpoint(path)
    net = build_net(data, path)
    check_compatible(net.cfg, sim, path)
    arch = data.get("arch", DEFAULT_ARCH)
    policy = LearnedPolicy(sim, net, deterministic=deterministic, device=device, name=f"{arch}:{Path(path).name}")
    policy.planner = trained_planner(data)
    return policy


def trained_planner(data: dict[str, Any]) -> PlannerConfig | None:
    """The global planner a checkpoint's network was trained with, if it was (its training
    scenario's ``sim.planner``; files from before the planner existed: none)."""
    planner = data.get("scenario", {}).get("sim", {}).get("planner")
    if not planner or not planner.get("enabled"):
        return None
    return PlannerConfig.model_validate(planner)


# --------------------------------------------------------------- conversion
def convert_checkpoint(source: Path, dest: Path | None = None) -> tuple[Path, bool]:
    """Rewrite a format-1 checkpoint in the safe format at ``dest`` (default: in place);
    returns (the file written or found, whether it was converted).

    The one function that unpickles a checkpoint with ``weights_only=False``, which can run
    code hidden in the file: call it only on the user's explicit request, for a file they trust.
    """
    source = resolve_path(source)
    dest = source if dest is None else Path(dest)
    if dest.is_dir():
        dest = dest / source.name
    try:
        data = read_checkpoint(source)
    except CheckpointError:
        data = None  # not in the safe format: the old reader below decides
    if data is not None:
        if dest != source:
            save_checkpoint(dest, _payload_of(data))
        return dest, False
    try:
        data = torch.load(source, map_location="cpu", weights_only=False)
    except Exception as e:
        raise CheckpointError(f"{source}: not a readable checkpoint ({type(e).__name__}: {first_line(e)})") from None
    if not isinstance(data, dict) or data.get("kind") != "hamron":
        raise CheckpointError(f"{source}: not a hamron checkpoint")
    if data.get("format_version") != UNSAFE_FORMAT_VERSION:
        raise CheckpointError(f"{source}: checkpoint format version {data.get('format_version')}, convert reads version {UNSAFE_FORMAT_VERSION}")
    payload = _payload_of(_upgrade_env_layout(data))
    try:
        to_safe(payload)
    except TypeError as e:
        raise CheckpointError(f"{source}: cannot convert: {e}") from None
    save_checkpoint(dest, payload)
    return dest, True


def _payload_of(data: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in data.items() if k not in ("format_version", "kind")}


def _upgrade_env_layout(data: dict[str, Any]) -> dict[str, Any]:
    """A format-1 training state written before the environment saved its own state kept its
    simulator state in ``carry.env_state`` and its RNG in ``rng.env``: move them to ``env``
    (``VectorEnv.state_dict()``'s layout)."""
    if "optimizer" not in data or "env" in data:
        return data
    carry = {k: v for k, v in data["carry"].items() if k != "env_state"}
    rng = {k: v for k, v in data["rng"].items() if k != "env"}
    return {**data, "carry": carry, "rng": rng, "env": {"state": data["carry"]["env_state"], "rng": data["rng"]["env"]}}
