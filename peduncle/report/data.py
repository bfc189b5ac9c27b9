"""Reading one trip's results from the storage root: its metrics, the previous trip's, the
detections' filter counts and the pose errors (held-out split only)."""

from __future__ import annotations

import json
import math
from typing import Any

import pyarrow.compute as pc

from ..datasets import DETECTIONS, METRICS, POSE_ERRORS
from ..storage import Storage


class ReportError(RuntimeError):
    """A report cannot be made (no metrics for the trip, a dataset missing or damaged)."""


def clean(value: Any) -> Any:
    """Floats that JSON and the template can hold (NaN/inf: None), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    return value


def eq(col: str, value: Any) -> Any:
    """A dataset filter: `col` equals `value`."""
    return pc.field(col) == value


def require(storage: Storage, name: str, trip: str) -> None:
    if not storage.keys(name):
        raise ReportError(
            f"report for trip {trip!r}: dataset {name!r} is missing in {storage.root} "
            "(run the steps before the report: ingest, build, detect, evaluate)"
        )


def trip_metrics(storage: Storage, trip: str, split: str) -> list[dict]:
    """The trip's metrics rows, by cultivar then model; ReportError when there are none."""
    require(storage, METRICS, trip)
    rows = storage.read(METRICS, filter=eq("trip", trip) & eq("split", split)).to_pylist()
    if not rows:
        trips = sorted(set(storage.read(METRICS, columns=["trip"]).column("trip").to_pylist()))
        raise ReportError(
            f"report: no metrics for trip {trip!r} (split {split!r}) in {storage.root}; "
            f"trips with metrics: {', '.join(trips) or 'none'} (run evaluate for this trip)"
        )
    return [clean(r) for r in sorted(rows, key=lambda r: (r["cultivar"], r["model"]))]


def previous_trip(storage: Storage, trip: str, split: str) -> tuple[str | None, list[dict]]:
    """The latest trip before this one (trip names sort by date) and its metrics rows."""
    cols = ["trip", "model", "cultivar", "split", "filtered_f1_at_operating", "filtered_best_f1"]
    cols.append("pose_cut_success_rate")
    rows = storage.read(METRICS, columns=cols, filter=eq("split", split)).to_pylist()
    earlier = sorted({r["trip"] for r in rows if r["trip"] < trip})
    if not earlier:
        return None, []
    return earlier[-1], [clean(r) for r in rows if r["trip"] == earlier[-1]]


def survivors(storage: Storage, trip: str, split: str) -> list[dict]:
    """Per detection: the points scored and those left after each filter step."""
    cols = ["cultivar", "model", "recording", "n_points", "survivors", "config", "detect_hash"]
    rows = storage.read(DETECTIONS, columns=cols, filter=eq("trip", trip) & eq("split", split))
    return rows.to_pylist()


def pose_errors(storage: Storage, trip: str, split: str) -> list[dict]:
    """The trip's pose errors per target RoI and model (none when poses were not evaluated)."""
    if not storage.keys(POSE_ERRORS):
        return []
    rows = storage.read(POSE_ERRORS, filter=eq("trip", trip) & eq("split", split))
    return clean(rows.to_pylist())


COUNT_COLUMNS = ["cultivar", "model", "recording", "stamp_ns", "n_points", "threshold", "grid"]
COUNT_COLUMNS += [f"{p}_{c}" for p in ("raw", "filtered") for c in ("tp", "fp", "fn")]


def frame_detections(storage: Storage, trip: str, split: str) -> list[dict]:
    """Per detection: its frame and its counts over the threshold grid (for the intervals)."""
    rows = storage.read(
        DETECTIONS, columns=COUNT_COLUMNS, filter=eq("trip", trip) & eq("split", split)
    )
    return rows.to_pylist()


HARDNESS_FILE = "sim-hardness.json"  # `peduncle sim-hardness --json <storage>/reports/...`


def read_hardness(storage: Storage) -> dict | None:
    """The single-cue rules' figures `peduncle sim-hardness` left in the storage's reports
    folder, if any (a damaged file is reported, not silently ignored)."""
    path = storage.path("reports", HARDNESS_FILE)
    if not storage.is_file(path):
        return None
    try:
        return json.loads(storage.read_bytes(path))
    except ValueError as exc:
        raise ReportError(f"{storage.location(path)}: not JSON ({exc})") from exc
