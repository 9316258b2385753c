"""Atomic file writes: a reader never sees half a file, and a failed write leaves the old one.

Every file hamron writes for others to read (scenarios, checkpoints, exports, progress) goes
through :func:`atomic_write`: the content is written to a temporary name in the same folder,
flushed to disk, then renamed over the target (a rename within one file system is atomic).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

# Fault injection for the tests, off unless set: "NAME:K" makes the K-th atomic write of a file
# called NAME in this process stop between writing and renaming (see :func:`_pause_if_asked`).
FAULT_PAUSE_ENV = "HAMRON_FAULT_PAUSE_BEFORE_RENAME"
FAULT_PAUSE_S = 120.0
_writes_by_name: dict[str, int] = {}  # atomic writes per file name in this process (for the hook)


def atomic_write(path: os.PathLike | str, write: Callable[[str], None], mode: int = 0o644) -> Path:
    """Call ``write(tmp_path)`` to fill a temporary file beside ``path``, then rename it into place.

    The parent folder is created if needed; on any error the temporary file is removed and the
    previous ``path`` (if any) is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path), suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes it private; the file is meant to be shared
        _pause_if_asked(path, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: os.PathLike | str, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def write_report(markdown: str, result: dict, out: os.PathLike | str | None, json_path: os.PathLike | str | None) -> None:
    """A command's report: the markdown to ``out`` and ``result`` as JSON to ``json_path`` (each
    when given; folders made, files written atomically)."""
    import json

    for path, body in ((out, markdown), (json_path, None)):
        if path is None:
            continue
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, body if body is not None else json.dumps(result, indent=2, allow_nan=False) + "\n")


def temporary_prefix(path: Path) -> str:
    """How the temporary files of :func:`atomic_write` for ``path`` begin (``.NAME.``)."""
    return f".{Path(path).name}."


def remove_stale_temporaries(path: os.PathLike | str) -> list[Path]:
    """Delete the temporary files a killed writer of ``path`` left beside it; returns them.
    Only for a file that no other process is writing now."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    stale = sorted(path.parent.glob(f"{temporary_prefix(path)}*.tmp"))
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def _pause_if_asked(path: Path, tmp: str) -> None:
    """The test hook of :data:`FAULT_PAUSE_ENV`: the chosen write stops with the new content
    complete in ``tmp`` and the old ``path`` untouched, says so on stderr and waits (to be killed)."""
    spec = os.environ.get(FAULT_PAUSE_ENV)
    if not spec:
        return
    name, _, k = spec.rpartition(":")
    if path.name != name:
        return
    _writes_by_name[name] = _writes_by_name.get(name, 0) + 1
    if _writes_by_name[name] == int(k):
        print(f"hamron fault hook: paused before renaming {tmp} to {path}", file=sys.stderr, flush=True)
        time.sleep(FAULT_PAUSE_S)
