"""Reading a recording back: its recording id, entity paths, scalars, its blueprint's layout and a
JSON summary."""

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


def read_blueprint(path: Path) -> dict | None:
    """What the (first) blueprint store of ``path`` lays out, or None when it has none:
    ``{"application_id", "timeline" (of the time panel), "containers": [names, sorted],
    "views": [{"kind" ("2D", "TimeSeries", ...), "name", "origin"}, sorted by origin then name]}``."""
    reader = RrdReader(Path(path))
    stores = reader.blueprints()
    if not stores:
        return None
    fields: dict[str, dict[str, object]] = {}  # entity path -> component column -> its last value
    for chunk in reader.stream(store=stores[0]).to_chunks():
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.split(":")[0] in ("ViewBlueprint", "ContainerBlueprint", "TimePanelBlueprint"):
                values = [v for v in rb.column(name).to_pylist() if v]
                if values:
                    fields.setdefault(chunk.entity_path, {})[name] = values[-1][0]
    views = [
        {
            "kind": f.get("ViewBlueprint:class_identifier"),
            "name": f.get("ViewBlueprint:display_name"),
            "origin": f.get("ViewBlueprint:space_origin"),
        }
        for f in fields.values()
        if "ViewBlueprint:class_identifier" in f
    ]
    return {
        "application_id": stores[0].application_id,
        "timeline": next((f["TimePanelBlueprint:timeline"] for f in fields.values() if "TimePanelBlueprint:timeline" in f), None),
        "containers": sorted(f["ContainerBlueprint:display_name"] for f in fields.values() if "ContainerBlueprint:display_name" in f),
        "views": sorted(views, key=lambda v: (str(v["origin"]), str(v["name"]))),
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
