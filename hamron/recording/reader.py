"""Reading a recording back: its recording id, entity paths, scalars and a JSON summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from hamron.recording.layout import STEP
from hamron.sim.metrics import finite_or_none

SCALARS_COLUMN = "Scalars:scalars"
ROW_ID_COLUMN = "rerun.controls.RowId"


def rrd_state(path: Path) -> str:
    """'missing', 'empty' (no recording store: nothing was logged), 'ok', or 'bad' (unreadable)."""
    if not path.exists():
        return "missing"
    try:
        return "ok" if RrdReader(path).recordings() else "empty"
    except Exception:
        return "bad"


def recording_id_of(path: Path) -> str:
    """The recording id of the (first) recording in ``path``."""
    recs = RrdReader(Path(path)).recordings()
    if not recs:
        raise ValueError(f"{path} holds no recording")
    return recs[0].recording_id


def entity_paths(path: Path) -> set[str]:
    """Every entity path with data in the recording (without the leading '/')."""
    return {c.entity_path.lstrip("/") for c in RrdReader(Path(path)).stream().to_chunks() if not c.is_empty}


def read_scalars(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Entity path -> [(step, value)] of every ``Scalars`` on the ``step`` timeline, sorted by
    step, then by logging order (a step logged again after a resume from an older checkpoint
    appears twice, the later value last). Duplicate rows (same row id) are dropped."""
    rows: dict[str, dict[bytes, tuple[int, float]]] = {}
    for chunk in RrdReader(Path(path)).stream().to_chunks():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if SCALARS_COLUMN not in names or STEP not in names:
            continue
        out = rows.setdefault(chunk.entity_path.lstrip("/"), {})
        for rid, step, val in zip(
            rb.column(ROW_ID_COLUMN).to_pylist(),
            rb.column(STEP).to_pylist(),
            rb.column(SCALARS_COLUMN).to_pylist(),
            strict=True,
        ):
            if step is None or not val or val[0] is None:
                continue
            out[rid] = (int(step), float(val[0]))
    return {
        name: [r[1] for r in sorted(d.items(), key=lambda kv: (kv[1][0], kv[0]))] for name, d in sorted(rows.items())
    }




def summarize_recording(path: Path) -> dict:
    """A small JSON-safe summary: ``{"recording_id", "application_id", "scalars": {name: {"count",
    "first_step", "last_step", "last", "min", "max"}}}`` (non-finite values as None; min/max over
    the finite values)."""
    recs = RrdReader(Path(path)).recordings()
    scalars = {}
    for name, series in read_scalars(path).items():
        vals = np.array([v for _, v in series])
        finite = vals[np.isfinite(vals)]
        scalars[name] = {
            "count": len(series),
            "first_step": series[0][0],
            "last_step": series[-1][0],
            "last": finite_or_none(series[-1][1]),
            "min": float(finite.min()) if len(finite) else None,
            "max": float(finite.max()) if len(finite) else None,
        }
    return {
        "recording_id": recs[0].recording_id if recs else None,
        "application_id": recs[0].application_id if recs else None,
        "scalars": scalars,
    }
