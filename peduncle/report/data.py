"""Reading one trip's results from the storage root: its metrics, the previous trip's, the
detections' filter counts, the pose errors (held-out split only), its RoIs' sites; and what the
reports folder already holds (every trip's ``summary.json``)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from ..datasets import DETECTIONS, FRAMES, GROUND_TRUTH, METRICS, POSE_ERRORS, ROIS, SPLITS
from ..hashing import json_safe as clean
from ..storage import REPORTS, Storage, check_partition_value

ALL_SPLITS = "all"  # evaluation.split for every frame, training ones included


class ReportError(RuntimeError):
    """A report cannot be made (no metrics for the trip, a dataset missing or damaged)."""


def eq(col: str, value: Any) -> Any:
    """A dataset filter: `col` equals `value`."""
    return pc.field(col) == value


def of_trip_and_split(trip: str, split: str) -> Any:
    """The rows of `trip` in `split` (every split for ``all``: no row carries that value, so
    an equality once left the pages without detections, RoIs or intervals)."""
    return eq("trip", trip) if split == ALL_SPLITS else eq("trip", trip) & eq("split", split)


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
        stored = storage.read(METRICS, columns=["trip", "split"]).to_pylist()
        trips = sorted({r["trip"] for r in stored if r["split"] == split})
        other = sorted({r["split"] for r in stored if r["trip"] == trip})
        raise ReportError(
            f"report: no metrics for trip {trip!r} (split {split!r}) in {storage.root}; "
            + (
                f"it was evaluated on split {', '.join(other)} only (give the same "
                "evaluation.split to report, or evaluate again)"
                if other
                else _why_no_metrics(storage, trip, split)
                or f"trips with metrics of that split: {', '.join(trips) or 'none'} (run "
                "evaluate for this trip)"
            )
        )
    return [clean(r) for r in sorted(rows, key=lambda r: (r["cultivar"], r["model"]))]


def _why_no_metrics(storage: Storage, trip: str, split: str) -> str | None:
    """Why evaluate can give the trip no figures, as its datasets tell, or None (it can: run
    it). "Run evaluate" once came right after evaluate had passed over the trip (sweep 13, U7)."""

    def rows(name: str, columns: list[str], where: Any) -> pa.Table | None:
        return storage.read(name, columns, where) if storage.keys(name) else None

    if not (frames := rows(FRAMES, ["trip"], eq("trip", trip))) or not frames.num_rows:
        return None  # no such trip: the caller names those that have figures
    where = of_trip_and_split(trip, split)
    labels = rows(ROIS, ["labels_crop"], where)
    if not labels or not labels.num_rows:
        return (
            "nothing to evaluate: it has no RoIs of that split (its recordings are in another "
            "split, not built yet, or the pepper detector found no fruit; a held-out trip is "
            "built with --split test)"
        )
    if not (dets := rows(DETECTIONS, ["split"], where)) or not dets.num_rows:
        return "it has no detections of that split: run detect, then evaluate"
    labelled = labels.num_rows > labels.column(0).null_count
    truth = rows(GROUND_TRUTH, ["trip"], eq("trip", trip))
    if not labelled and not (truth and truth.num_rows):
        return (
            "nothing to evaluate: none of its RoIs is labelled and no ground truth is stored for "
            "it (ingest it with --annotations, or evaluate --ground-truth)"
        )
    return None


def trip_order(storage: Storage) -> Callable[[str], tuple[str, str]]:
    """The sort key of a trip: its first frame's date, then its name (a trip named by its date
    sorts the same either way; `week9` and `week10` once sorted by name, the later first)."""
    first: dict[str, str] = {}
    if storage.keys(FRAMES):
        for r in storage.read(FRAMES, columns=["trip", "date"]).to_pylist():
            if r["date"] and (r["trip"] not in first or r["date"] < first[r["trip"]]):
                first[r["trip"]] = r["date"]
    return lambda trip: (first.get(trip, trip), trip)


def previous_trip(
    storage: Storage, trip: str, split: str, scored_with: str | None = None
) -> tuple[str | None, list[dict]]:
    """The latest trip before this one (`trip_order`) and its metrics rows, of those scored
    with the evaluation settings `scored_with` (an `evaluation_hash`; rows before it: any)."""
    cols = ["trip", "model", "cultivar", "split", "filtered_f1_at_operating", "filtered_best_f1"]
    cols += ["pose_cut_success_rate", "pixel_f1_at_operating", "evaluation_hash"]
    rows = [
        r
        for r in storage.read(METRICS, columns=cols, filter=eq("split", split)).to_pylist()
        if scored_with is None or r.pop("evaluation_hash") in (None, scored_with)
    ]
    order = trip_order(storage)
    earlier = sorted({r["trip"] for r in rows if order(r["trip"]) < order(trip)}, key=order)
    if not earlier:
        return None, []
    return earlier[-1], [clean(r) for r in rows if r["trip"] == earlier[-1]]


def survivors(storage: Storage, trip: str, split: str) -> list[dict]:
    """Per detection: the points scored and those left after each filter step."""
    cols = ["cultivar", "model", "model_version", "recording", "n_points", "survivors", "config"]
    cols += ["detect_hash", "recording_sha256"]
    rows = storage.read(DETECTIONS, columns=cols, filter=of_trip_and_split(trip, split))
    return rows.to_pylist()


def pose_errors(
    storage: Storage, trip: str, split: str, columns: list[str] | None = None
) -> list[dict]:
    """The trip's pose errors per target RoI and model (none when poses were not evaluated);
    `columns`: those only (default: every one)."""
    if not storage.keys(POSE_ERRORS):
        return []
    rows = storage.read(POSE_ERRORS, columns=columns, filter=of_trip_and_split(trip, split))
    return clean(rows.to_pylist())


COUNT_COLUMNS = ["cultivar", "model", "recording", "stamp_ns", "n_points", "threshold", "grid"]
COUNT_COLUMNS += ["pepper_index", "is_target"]
COUNT_COLUMNS += [f"{p}_{c}" for p in ("raw", "filtered") for c in ("tp", "fp", "fn")]


def frame_detections(storage: Storage, trip: str, split: str) -> list[dict]:
    """Per detection: its frame and its counts over the threshold grid (for the intervals; a
    colour-only RoI's are pixel counts, with no filtered ones), its RoI and whether it is a
    target (for `tables.depth_coverage`)."""
    rows = storage.read(DETECTIONS, columns=COUNT_COLUMNS, filter=of_trip_and_split(trip, split))
    return rows.to_pylist()


def detected_frames(storage: Storage, trip: str, split: str) -> list[dict]:
    """The frames (cultivar, recording, stamp_ns) of the trip's detections in `split`."""
    if not storage.keys(DETECTIONS):
        return []
    cols = ["cultivar", "recording", "stamp_ns"]
    return storage.read(DETECTIONS, columns=cols, filter=of_trip_and_split(trip, split)).to_pylist()


HARDNESS_FILE = "sim-hardness.json"  # `peduncle sim-hardness --out <storage>/reports/...`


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


def root_location(storage: Storage) -> str:
    """The storage root as the pages name it: absolute for a local root (a page is read from
    anywhere, and a copied folder must still say where its data lives), a URL as given."""
    return storage.root if "://" in storage.root else str(Path(storage.root).resolve())


def trip_rois(storage: Storage, trip: str) -> list[dict]:
    """The trip's RoIs (every split): their frame, site, whether each is a target, split."""
    if not storage.keys(ROIS):
        return []
    cols = ["cultivar", "recording", "recording_sha256", "stamp_ns", "site", "is_target", "split"]
    return storage.read(ROIS, columns=cols, filter=eq("trip", trip)).to_pylist()


def split_frames(storage: Storage, trip: str, split: str) -> list[dict]:
    """Every frame of the trip in `split` (of every built recording for ``all``), with RoIs or
    without (cultivar, recording, stamp_ns, site): a frame's split is its recording's, as its
    RoIs store it or, for a recording without any RoI, the ``splits`` dataset. Frames of
    recordings never built have no split and are left out; none without a frames dataset. A frame
    in which the pepper detector found no fruit once dropped out of the report's frame counts and
    its breakdown by site (sweep 15, W5)."""
    if not storage.keys(FRAMES):
        return []
    split_of: dict[tuple[str, str], str] = {}
    for name in (SPLITS, ROIS):  # the RoIs' split over the splits dataset's
        if storage.keys(name):
            cols = ["cultivar", "recording", "split"]
            for r in storage.read(name, columns=cols, filter=eq("trip", trip)).to_pylist():
                split_of[r["cultivar"], r["recording"]] = r["split"]
    cols = ["cultivar", "recording", "stamp_ns", "site"]
    rows = storage.read(FRAMES, columns=cols, filter=eq("trip", trip)).to_pylist()
    return [
        r
        for r in rows
        if (r["cultivar"], r["recording"]) in split_of
        and split in (ALL_SPLITS, split_of[r["cultivar"], r["recording"]])
    ]


def trip_dates(storage: Storage, trip: str) -> list[str]:
    """The dates the trip's frames name (none known: no frames dataset, or no date given)."""
    if not storage.keys(FRAMES):
        return []
    dates = storage.read(FRAMES, columns=["date"], filter=eq("trip", trip)).column("date")
    return sorted({d for d in dates.to_pylist() if d})


def reported_trips(storage: Storage) -> dict[str, dict]:
    """Every ``reports/<trip>/summary.json`` in the storage, by trip: what has a report, from
    this run or earlier ones (a damaged summary is reported, not silently left out)."""
    out = {}
    for info in storage.list_dir(storage.path(REPORTS)):
        try:  # index.html, _trends/, sim-hardness.json: not trip folders
            trip = check_partition_value("trip", info.base_name)
        except ValueError:
            continue
        path = storage.report_path(trip, "summary.json")
        if not storage.is_file(path):
            continue
        try:
            out[trip] = json.loads(storage.read_bytes(path))
        except ValueError as exc:
            raise ReportError(f"{storage.location(path)}: not JSON ({exc})") from exc
    return out
