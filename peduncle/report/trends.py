"""The trend pages: one per cultivar (and one across cultivars) at
``<storage>/reports/_trends/<cultivar>.html``, a section per model with its headline figures over
every trip of the metrics dataset, in date order (trip names sort by date, the rule of "since the
previous trip"), as a table and a plot.

The figures are the ones the trip pages lead with (section 2: at the operating thresholds chosen
on validation): F1 before and after the filter, precision and recall after it, cut success
beside the old rule's, the typical cut-point error, and for colour-only RoIs (no depth) the
pixel-wise F1, precision and recall; the frames and target fruit counted as the trip pages count
them (every frame of the split and every target fruit, those without a RoI too:
`tables.full_counts`); all from the metrics dataset, so a trip that
was evaluated but never reported is on the trend too. The metrics store no intervals: the 95%
intervals are those each trip's own report computed (the bootstrap over that trip's frames, kept
in its ``summary.json``), shown only where that report is of the same split and model version. A
trip never reported, or evaluated again with a newer model since its report, shows its figure
without one (rerun its report to get it): no report rereads and resamples every trip.

`write_reports` rewrites every trend page (the trip it reports may change any of them), and
removes those of cultivars no longer in the metrics.
"""

from __future__ import annotations

import pyarrow.compute as pc

from .. import artefacts
from ..datasets import DETECTIONS, METRICS
from ..detectors import display_name
from ..storage import Storage
from ..training_data import learnt_from
from .data import (
    ALL_SPLITS,
    clean,
    detected_frames,
    eq,
    of_trip_and_split,
    pose_errors,
    split_frames,
    trip_order,
    trip_rois,
)
from .tables import frames_without_rois, full_counts, versions_cell

FIGURES = {  # metrics column: where its interval is in a trip's summary.json model entry
    "raw_f1_at_operating": "f1_raw_ci95",
    "filtered_f1_at_operating": "f1_filtered_ci95",
    "pose_cut_success_rate": "cut_success_ci95",
    "heuristic_cut_success_rate": "heuristic_cut_success_ci95",
    "pixel_f1_at_operating": "f1_pixel_ci95",
}
COLUMNS = ["trip", "model", "cultivar", "model_kind", "model_version", "frames", "targets"]
COLUMNS += [*FIGURES, "filtered_precision_at_operating", "filtered_recall_at_operating"]
COLUMNS += ["pose_cut_point_error_mm_median", "point_rois", "pixel_rois"]
COLUMNS += ["pixel_precision_at_operating", "pixel_recall_at_operating"]


def trend_rows(
    storage: Storage, split: str, summaries: dict[str, dict], scored_with: str | None = None
) -> dict[str, dict]:
    """cultivar -> model -> its metrics rows (`COLUMNS`) over trips in date order, each with
    the intervals its trip's report computed (``<column>_ci95``, None where there is none) and
    the link to that report's page from a trend page (``report``, None without one). Rows
    scored with other evaluation settings than `scored_with` (an `evaluation_hash`) are left
    out: one page once set two cut tests side by side."""
    if not storage.keys(METRICS):
        return {}
    rows = [
        r
        for r in storage.read(
            METRICS, columns=[*COLUMNS, "evaluation_hash"], filter=eq("split", split)
        ).to_pylist()
        if scored_with is None or r.pop("evaluation_hash") in (None, scored_with)
    ]
    for r in rows:
        r.pop("evaluation_hash", None)
    rows = _full_counts(storage, split, rows)
    out: dict[str, dict[str, list[dict]]] = {}
    order = trip_order(storage)
    for r in sorted(clean(rows), key=lambda r: (r["cultivar"], r["model"], order(r["trip"]))):
        summary = summaries.get(r["trip"], {})
        page = summary.get("cultivars", {}).get(r["cultivar"], {})
        if summary.get("split") != split:  # a detections-only report, or another split's
            page = {}
        entry = page.get("models", {}).get(r["model"], {})
        same = entry.get("model_version") == r["model_version"]
        for column, interval in FIGURES.items():
            r[f"{column}_ci95"] = entry.get(interval) if same else None
        # whether the model learnt from the trip's test recordings: as its report found, or,
        # the report older than these figures, found now (sweep 21, C2: a retrained model's
        # row unmarked); None: unknown (the model no longer stored: C4)
        if same:
            r["not_held_out"] = (
                None
                if r["model"] in summary.get("held_out_unknown_models", ())
                else r["model"] in summary.get("not_held_out_models", ())
            )
        else:
            r["not_held_out"] = learnt_from_trip(
                storage, r["trip"], split, r["model"], r["model_version"]
            )
        if same and entry.get("mixed_versions"):  # its figures pool detections of several
            r["model_version"] = versions_cell(entry["mixed_versions"])
        r["report"] = f"../{r['trip']}/{r['cultivar']}.html" if page else None
        out.setdefault(r["cultivar"], {}).setdefault(r["model"], []).append(r)
    return out


def learnt_from_trip(
    storage: Storage, trip: str, split: str, model: str, version: str
) -> bool | None:
    """Whether `model@version` learnt from recordings of `trip` it scored in `split` (by bytes
    or frames: `learnt_from`), on any split (a training split's figures are its own training
    data: sweep 22, D2); None when the model is no longer stored (unknown)."""
    path = artefacts.resolve(storage, model, version)
    if path is None:
        return None
    where = of_trip_and_split(trip, split) & (pc.field("model") == model)
    shas = set(
        storage.read(DETECTIONS, columns=["recording_sha256"], filter=where).column(0).to_pylist()
    )
    return bool(learnt_from(storage, artefacts.read_manifest(storage, path), shas))


def _full_counts(storage: Storage, split: str, rows: list[dict]) -> list[dict]:
    """The rows with frames and targets counting every frame of the split and every target
    fruit, as the trip pages count them (`tables.full_counts`): a frame without any RoI once
    dropped out of the trend's counts (sweep 15, W5)."""
    out = []
    for trip in sorted({r["trip"] for r in rows}):
        errors = pose_errors(
            storage, trip, split, ["model", "cultivar", "recording", "stamp_ns", "pepper_index"]
        )
        rois = [r for r in trip_rois(storage, trip) if split in (ALL_SPLITS, r["split"])]
        dets = detected_frames(storage, trip, split)
        no_roi = frames_without_rois(split_frames(storage, trip, split), rois, errors, dets)
        out += full_counts([r for r in rows if r["trip"] == trip], no_roi, errors)
    return out


def sections(by_model: dict[str, list[dict]]) -> list[dict]:
    """A trend page's sections, one per model by name (the plot is drawn by the caller), with
    the columns its trips have: point-wise ones (filter, cut) where some trip had RoIs with
    depth, pixel-wise ones where some trip had colour-only RoIs."""
    out = []
    for model, rows in sorted(by_model.items()):
        pixels = any(r.get("pixel_rois") for r in rows)
        out.append(
            {
                "model": model,
                "kind": display_name(rows[-1]["model_kind"]),
                "rows": rows,
                "versions": len({r["model_version"] for r in rows}),
                "points": any(r.get("point_rois") for r in rows) or not pixels,
                "pixels": pixels,
            }
        )
    return out
