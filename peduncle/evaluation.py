"""Evaluation: detections against labels and the simulator's truth -> the `metrics` and
`pose_errors` datasets.

Per trip and model, for each cultivar and for all together, on one split (config
`evaluation.split`, the held-out test split by default):

- point-wise precision-recall curves over the threshold grid, raw (scores only) and after the
  5-step filter, summed over RoIs from the per-RoI counts detection stored; best F1, its threshold,
  average precision; pixel-wise raw curves for colour-only RoIs;
- for target RoIs with simulator truth (the `ground_truth` dataset): the cutting pose's position
  error (from the true centreline and from the true cut point) and axis error, and whether a cut
  there succeeds, beside the same for the robot's old heuristic pose;
- counts (frames, fruit seen, peduncles found) and scoring throughput.

Evaluation reads small columns only and is recomputed whole each time (seconds); its parts are
keyed by trip, model and split, so a rerun replaces them.
"""

from __future__ import annotations

import itertools
import logging
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from . import artefacts, detectors
from .codecs import CodecError, decode_png
from .config import PipelineConfig
from .datasets import DETECTIONS, FRAMES, GROUND_TRUTH, METRICS, POSE_ERRORS, ROIS, SPLITS
from .hashing import sha256_json, sha256_text
from .metrics import (
    POSITIVE,
    Counts,
    CutRule,
    CutTruth,
    at_threshold,
    axis_angle_deg,
    bootstrap_samples,
    ci95,
    cut_succeeds,
    f1_of_counts,
    grid_index,
    point_to_polyline,
    pr_curve,
)
from .names import check_directory, listed
from .pose import tool_frame
from .sim.truth import TruthError, fruit_boxes, read_truth
from .splits import TEST
from .storage import Storage, partition_filter
from .training_data import data_changed, learnt_from

_log = logging.getLogger(__name__)

ALL = detectors.ALL_CULTIVARS  # the metrics' cultivar for every cultivar together
DETECTION_COLUMNS = [
    "cultivar",
    "trip",
    "model",
    "recording",
    "recording_sha256",
    "stamp_ns",
    "pepper_index",
    "is_target",
    "split",
    "model_kind",
    "model_version",
    "detect_hash",
    "threshold",
    "n_points",
    "pixel_scores",
    "pose_position",
    "pose_axis",
    "pose_quaternion",
    "heuristic_position",
    "heuristic_axis",
    "grid",
    "raw_tp",
    "raw_fp",
    "raw_fn",
    "filtered_tp",
    "filtered_fp",
    "filtered_fn",
    "score_seconds",
]


class EvaluationError(RuntimeError):
    pass


def _key(*parts: str) -> str:
    return sha256_text("/".join(parts), 32)


# ------------------------------------------------------------------------------- ground truth


# a ground-truth row as `ingest_ground_truth` writes it (the partition columns aside)
GROUND_TRUTH_COLUMNS = [
    "recording",
    "stamp_ns",
    "centreline",
    "peduncle_radius_m",
    "cut_point",
    "cut_axis",
    "fruit_centre",
    "fruit_top",
    "fruit_boxes",
]


# the truth's geometry, every number of which a pose is scored against
TRUTH_GEOMETRY = ["peduncle_centreline", "peduncle_radius_m", "cut_point", "cut_axis"]
TRUTH_GEOMETRY += ["fruit_centre", "fruit_top"]


def truth_row_problem(row: dict) -> str | None:
    """What makes a truth row unusable (a missing or non-finite number, a negative radius), or
    None. A NaN cut point once made every cut-point error median NaN (and `evaluate --json`
    invalid JSON), a negative radius was stored, both unsaid (sweep 11)."""
    for name in TRUTH_GEOMETRY:
        value = row.get(name)
        try:
            a = np.asarray(value, np.float64).ravel()  # None (also nested) reads as NaN
        except (TypeError, ValueError):
            return f"{name} is not numbers ({str(value)[:60]})"
        if not a.size or not np.all(np.isfinite(a)):
            return f"{name} is missing or not finite ({str(value)[:60]})"
    if row["peduncle_radius_m"] < 0:
        return f"peduncle_radius_m is negative ({row['peduncle_radius_m']})"
    return None


def ingest_ground_truth(
    storage: Storage,
    directory: str | Path,
    cfg: PipelineConfig = PipelineConfig(),
    trip: str | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> int:
    """The simulator's per-frame truth (`ground_truth/*.parquet` of a simulated trip) into the
    `ground_truth` dataset, one part per ingested recording (of `trip`, if given) whose name and
    stamps the truth rows carry. The visible fruit's boxes (from the part and instance labels) are kept for scoring the
    pepper detector. Returns the rows written. A `directory` that is not one raises
    FileNotFoundError / NotADirectoryError (bad input), one without truth files EvaluationError.
    A trip whose stored truth this changes loses its metrics and pose errors, every model's
    (scored against the old truth); the same truth again changes nothing. When some files
    match and others match no stored frame, `on_warning` is told which (a truth file matching
    nothing at all is the caller's to say: it knows where the recordings went). Rows with a
    missing or non-finite number or a negative radius (`truth_row_problem`) are skipped, and
    `on_warning` told the file, recording, stamp and field: the others stay usable; a skipped
    frame's truth stored before goes too (it was replaced by the rows given)."""
    warn = on_warning or _log.warning
    check_directory(directory, "ground truth")
    # a truth row belongs to the ingested frame with its recording name and stamp: names repeat
    # across trips (both may hold a run_000), and a recording copied into two trips has both
    frames = storage.read(
        FRAMES,
        columns=["cultivar", "trip", "recording", "stamp_ns"],
        filter=partition_filter(None, trip),
    )
    homes: dict[tuple[str, int], set[tuple[str, str]]] = {}
    for f in frames.to_pylist():
        homes.setdefault((f["recording"], f["stamp_ns"]), set()).add((f["cultivar"], f["trip"]))
    cols = [
        "recording",
        "stamp_ns",
        "cultivar",
        "peduncle_centreline",
        "peduncle_radius_m",
        "cut_point",
        "cut_axis",
        "fruit_centre",
        "fruit_top",
        "parts_png",
        "instances_png",
    ]
    written = 0
    changed: set[str] = set()
    unmatched: list[str] = []  # files none of whose rows is a stored frame
    try:
        truth = list(read_truth(directory, cols))
    except TruthError as exc:
        raise EvaluationError(str(exc)) from exc
    skipped: list[str] = []
    refused: set[tuple[str, int]] = set()  # frames whose given truth was skipped
    for path, rows in truth:
        parts: dict[tuple[str, str, str], list[dict]] = {}
        # a file whose rows are all skipped still matched: it is not "another trip's"
        # (a file whose every frame another file gave too is not "unmatched" either)
        if rows and not any(
            _truth_homes(homes.get((r["recording"], r["stamp_ns"]), ()), r) for r in rows
        ):
            unmatched.append(path.name)
        for r in rows:
            problem = truth_row_problem(r)
            if problem is not None:
                skipped.append(f"{path} {r['recording']} stamp {r['stamp_ns']}: {problem}")
                refused.add((r["recording"], r["stamp_ns"]))
                continue
            for cultivar, home in _truth_homes(homes.get((r["recording"], r["stamp_ns"]), ()), r):
                parts.setdefault((cultivar, home, r["recording"]), []).append(r)
        for (cultivar, home, recording), group in parts.items():
            out = [
                {
                    "recording": recording,
                    "stamp_ns": r["stamp_ns"],
                    "centreline": np.asarray(r["peduncle_centreline"], np.float64).ravel().tolist(),
                    "peduncle_radius_m": r["peduncle_radius_m"],
                    "cut_point": r["cut_point"],
                    "cut_axis": r["cut_axis"],
                    "fruit_centre": r["fruit_centre"],
                    "fruit_top": r["fruit_top"],
                    "fruit_boxes": _fruit_boxes(r, cfg, f"{path} frame {r['stamp_ns']}"),
                }
                for r in group
            ]
            where = {"cultivar": cultivar, "trip": home}
            # parts were once keyed by the name alone, so another trip's run_000 replaced them
            legacy = (
                f"{storage.partition_path(GROUND_TRUTH, where)}/{_key('truth', recording)}.parquet"
            )
            if storage.is_file(legacy):
                storage.delete_file(legacy)
            key = _key("truth", cultivar, home, recording)
            # merged per frame: a file holding some frames of a recording once replaced its
            # whole stored truth (the others' truth deleted, cut success over fewer targets)
            before = storage.read_key(GROUND_TRUTH, key, GROUND_TRUTH_COLUMNS).to_pylist()
            new = {r["stamp_ns"] for r in out}
            kept = [
                r
                for r in before
                if r["stamp_ns"] not in new
                and (recording, r["stamp_ns"]) in homes
                and (recording, r["stamp_ns"]) not in refused
            ]
            storage.replace(GROUND_TRUTH, key, out + kept, **where)
            written += len(out)
            if storage.read_key(GROUND_TRUTH, key, GROUND_TRUTH_COLUMNS).to_pylist() != before:
                changed.add(home)
    if skipped:
        warn(
            f"ground truth {directory}: {len(skipped)} frame(s) skipped, their truth unusable: "
            + listed(skipped, 5, "; ")
        )
    if written and unmatched and on_warning is not None:
        # once dropped unsaid while the other files matched (sweep 10, R10)
        on_warning(
            f"ground truth {directory}: {len(unmatched)} of {len(truth)} file(s) match no stored "
            + (f"frame of trip {trip}" if trip else "frame")
            + f" (recordings not ingested, or another trip's), not used: {listed(unmatched, 5)}"
        )
    given = {r["recording"] for _, rows in truth for r in rows}
    changed |= _drop_orphan_truth(storage, homes, given, trip)  # the caller's trip, or all
    # figures scored against the truth replaced are of another truth: every model's go (the
    # evaluation that follows scores the models it is asked for again; once, the others' stayed
    # and one page set two truths side by side)
    for home in sorted(changed):
        drop_trip(storage, home)
    return written


def move_truth(
    storage: Storage,
    sources: Iterable[tuple[str, str, str]],
    to: tuple[str, str, str],
    stamps: set[int],
) -> set[str]:
    """Move the stored truth of a recording's frames from each (cultivar, trip, name) in
    `sources` to `to`, as ingest moved the frames there (the same bytes under another trip,
    cultivar or name): only the rows of `stamps`, the frames moved. The truth once stayed behind
    (sweep 13, U2 and U6: the new trip said it had no truth, the old one kept truth of frames it
    no longer held). Written before the sources are removed (a crash leaves both: the next
    `ingest_ground_truth` drops the orphan). The figures of every trip touched are of another
    truth now and go. Returns those trips."""
    sources = [s for s in sources if s != to]
    if not sources or not storage.keys(GROUND_TRUTH):
        return set()
    moved = []
    for cultivar, trip, name in sources:
        rows = storage.read_key(GROUND_TRUTH, _key("truth", cultivar, trip, name)).to_pylist()
        moved += [{**r, "recording": to[2]} for r in rows if r["stamp_ns"] in stamps]
    if not moved:
        return set()
    key = _key("truth", *to)
    here = storage.read_key(GROUND_TRUTH, key, GROUND_TRUTH_COLUMNS).to_pylist()
    new = {r["stamp_ns"] for r in moved}
    rows = [{c: r[c] for c in GROUND_TRUTH_COLUMNS} for r in moved]
    storage.replace(
        GROUND_TRUTH,
        key,
        rows + [r for r in here if r["stamp_ns"] not in new],
        cultivar=to[0],
        trip=to[1],
    )
    for cultivar, trip, name in sources:
        storage.delete_key(GROUND_TRUTH, _key("truth", cultivar, trip, name))
    trips = {t for _, t, _ in sources} | {to[1]}
    for trip in sorted(trips):
        drop_trip(storage, trip)
    return trips


def _drop_orphan_truth(
    storage: Storage, homes: dict, recordings: set[str], trip: str | None
) -> set[str]:
    """Remove the stored truth of `recordings` (of `trip`, if given) from each (cultivar, trip)
    that no longer holds their frames (re-ingested under another cultivar or trip: the truth
    stayed behind, and the trip's truth, keyed by name and stamp, held a frame twice). Returns
    the trips whose truth this changed."""
    if not storage.keys(GROUND_TRUTH):
        return set()
    places: dict[str, set[tuple[str, str]]] = {}
    for (recording, _), where in homes.items():
        places.setdefault(recording, set()).update(where)
    rows = storage.read(
        GROUND_TRUTH, columns=["cultivar", "trip", "recording"], filter=partition_filter(None, trip)
    ).to_pylist()
    orphans = {
        (r["cultivar"], r["trip"], r["recording"])
        for r in rows
        if r["recording"] in recordings
        and (r["cultivar"], r["trip"]) not in places.get(r["recording"], set())
    }
    for cultivar, t, recording in sorted(orphans):
        storage.delete_key(GROUND_TRUTH, _key("truth", cultivar, t, recording))
    return {t for _, t, _ in orphans}


def _truth_homes(homes: Iterable[tuple[str, str]], row: dict) -> list[tuple[str, str]]:
    """The stored (cultivar, trip)s a truth row of a recording's frame belongs to: in each trip,
    the frame of the truth's cultivar, or else the trip's only frame of that name and stamp (a
    recording ingested with ``--cultivar``: its truth once attached nowhere)."""
    by_trip: dict[str, list[str]] = {}
    for cultivar, trip in homes:
        by_trip.setdefault(trip, []).append(cultivar)
    out = []
    for trip, cultivars in sorted(by_trip.items()):
        if row["cultivar"] in cultivars:
            out.append((row["cultivar"], trip))
        elif len(cultivars) == 1:
            out.append((cultivars[0], trip))
    return out


def _fruit_boxes(row: dict, cfg: PipelineConfig, where: str) -> list[dict]:
    try:
        return fruit_boxes(row["parts_png"], row["instances_png"], cfg.pepper.min_area_px, where)
    except CodecError as exc:
        raise EvaluationError(str(exc)) from exc


def _truth(storage: Storage, trip: str) -> dict[tuple[str, int], dict]:
    if not storage.keys(GROUND_TRUTH):
        return {}
    t = storage.read(GROUND_TRUTH, filter=pc.field("trip") == trip)
    return {(r["recording"], r["stamp_ns"]): r for r in t.to_pylist()}


def _current_truth(
    storage: Storage,
    trip: str,
    frames: set[tuple[str, int]],
    on_warning: Callable[[str], None] | None,
) -> dict[tuple[str, int], dict]:
    """`_truth` of the frames the trip holds now (`frames`: its (recording, stamp)s): truth of a
    recording whose bytes were replaced since (other stamps under its name) once scored the new
    frames as all missed (sweep 13: pepper recall 0.0), unsaid; it is left out, and said."""
    truth = _truth(storage, trip)
    if not truth:
        return truth
    held = {k[0] for k in frames}
    stale = Counter(k[0] for k in truth if k[0] in held and k not in frames)
    for recording, n in sorted(stale.items()):
        if on_warning:
            on_warning(
                f"trip {trip}: the stored ground truth of {n} frame(s) of recording {recording} "
                "matches none of its frames now (its bytes were replaced since): not used; "
                "evaluate --ground-truth with the truth of the new bytes"
            )
    # truth of recordings the trip holds no frames of (a frames part deleted: sweep 22, D4)
    lost = sorted({k[0] for k in truth if k[0] not in held})
    if lost and on_warning:
        on_warning(
            f"trip {trip}: ground truth is stored for {len(lost)} recording(s) without frames in "
            f"the trip ({listed(lost)}: a frames part deleted or lost?): not scored; ingest "
            "them again to score them"
        )
    return {k: t for k, t in truth.items() if k[0] not in stale or k in frames}


def cut_truth(row: dict) -> CutTruth:
    centre, top = np.asarray(row["fruit_centre"]), np.asarray(row["fruit_top"])
    return CutTruth(
        np.asarray(row["centreline"], np.float64).reshape(-1, 3),
        float(row["peduncle_radius_m"]),
        centre,
        float(np.linalg.norm(top - centre)),
    )


# ------------------------------------------------------------------------------- pose errors


def cut_rule(cfg: PipelineConfig) -> CutRule:
    e = cfg.evaluation
    return CutRule(
        e.blade_width_m, e.blade_travel_m, e.end_margin, e.min_cut_angle_deg, e.cut_behind_tolerance
    )


def pose_error(
    position: list[float] | None,
    axis: list[float] | None,
    truth: dict,
    cfg: PipelineConfig,
) -> dict[str, Any]:
    """Errors of one pose against the truth, and whether a cut there succeeds (no pose: no
    errors, and the cut fails)."""
    if position is None or axis is None:
        return {
            "centreline_error_mm": None,
            "cut_point_error_mm": None,
            "axis_error_deg": None,
            "cut_success": False,
        }
    p = np.asarray(position, np.float64)
    ct = cut_truth(truth)
    pose = tool_frame(p, np.asarray(axis, np.float64))
    return {
        "centreline_error_mm": 1000.0 * point_to_polyline(p, ct.centreline)[0],
        "cut_point_error_mm": 1000.0 * float(np.linalg.norm(p - np.asarray(truth["cut_point"]))),
        "axis_error_deg": axis_angle_deg(pose.axis, np.asarray(truth["cut_axis"])),
        "cut_success": cut_succeeds(p, pose.rotation, ct, cut_rule(cfg)),
    }


def missed_targets(
    dets: list[dict], truth: dict, without_rois: Mapping[str, str] | None = None
) -> list[tuple[str, int]]:
    """The frames (recording, stamp_ns) of the detections' recordings, and of `without_rois`
    (recording -> split: recordings of the split in which the pepper detector found no RoI at
    all), whose target fruit has truth but no RoI: the pepper detector missed it."""
    recordings = {d["recording"] for d in dets} | set(without_rois or {})
    seen = {(d["recording"], d["stamp_ns"]) for d in dets if d["is_target"]}
    return [k for k in sorted(truth) if k[0] in recordings and k not in seen]


def labelled_positives(
    storage: Storage, trip: str, frames: list[tuple[str, int]], rois: list[dict]
) -> dict:
    """(recording, stamp_ns) -> the frame's labelled peduncle pixels outside every RoI of the
    frame (`rois`: their `roi_box`; pixels inside one are counted with that RoI), for the
    annotated frames among `frames`: a missed target's peduncle, all false negatives."""
    if not frames or not storage.keys(FRAMES):
        return {}
    wanted = set(frames)
    rows = storage.read(
        FRAMES,
        columns=["recording", "stamp_ns", "labels"],
        filter=(pc.field("trip") == trip) & pc.field("stamp_ns").isin([f[1] for f in frames]),
    ).to_pylist()
    boxes: dict[tuple[str, int], list[dict]] = {}
    for roi in rois:
        boxes.setdefault((roi["recording"], roi["stamp_ns"]), []).append(roi["roi_box"])
    out = {}
    for r in rows:
        key = (r["recording"], r["stamp_ns"])
        if key not in wanted or r["labels"] is None:
            continue
        positive = decode_png(r["labels"], np.uint8, f"labels {r['recording']}") == POSITIVE
        for b in boxes.get(key, []):
            positive[b["y0"] : b["y1"], b["x0"] : b["x1"]] = False
        out[key] = int(positive.sum())
    return out


def pose_error_rows(
    dets: list[dict],
    truth: dict,
    cfg: PipelineConfig,
    positives: dict | None = None,
    without_rois: Mapping[str, str] | None = None,
) -> list[dict]:
    """One `pose_errors` row per target fruit with truth in the detections' recordings: its
    target detection's errors, or, when the pepper detector found no RoI for it (a missed
    target), a row with no pose and a failed cut for the model and the old rule alike, with
    its labelled peduncle pixels (`positives`: `labelled_positives`), all false negatives."""
    out = []
    split_of = {**(without_rois or {}), **{d["recording"]: d["split"] for d in dets}}
    missed = pose_error(None, None, {}, cfg)
    for recording, stamp_ns in missed_targets(dets, truth, without_rois):
        out.append(
            {
                "cultivar": truth[recording, stamp_ns]["cultivar"],
                "recording": recording,
                "stamp_ns": stamp_ns,
                "pepper_index": None,
                "split": split_of[recording],
                "has_pose": False,
                "missed_positives": (positives or {}).get((recording, stamp_ns)),
                **missed,
                **{f"heuristic_{k}": v for k, v in missed.items()},
            }
        )
    for d in dets:
        t = truth.get((d["recording"], d["stamp_ns"]))
        if not d["is_target"] or t is None:
            continue
        mine = pose_error(d["pose_position"], d["pose_axis"], t, cfg)
        old = pose_error(d["heuristic_position"], d["heuristic_axis"], t, cfg)
        out.append(
            {
                "cultivar": d["cultivar"],
                "recording": d["recording"],
                "stamp_ns": d["stamp_ns"],
                "pepper_index": d["pepper_index"],
                "split": d["split"],
                "has_pose": d["pose_position"] is not None,
                "missed_positives": None,
                **mine,
                **{f"heuristic_{k}": v for k, v in old.items()},
            }
        )
    return out


def _quantiles(values: Iterable[float | None]) -> tuple[float | None, float | None]:
    v = np.asarray([x for x in values if x is not None], np.float64)
    v = v[np.isfinite(v)]  # a NaN (truth stored before it was checked) once made them NaN
    if not len(v):
        return None, None
    return float(np.median(v)), float(np.percentile(v, 90))


# ------------------------------------------------------------------------------- pepper detector


def box_iou(a: dict, b: dict) -> float:
    """Intersection over union of two half-open {x0, y0, x1, y1} pixel boxes."""
    w = min(a["x1"], b["x1"]) - max(a["x0"], b["x0"])
    h = min(a["y1"], b["y1"]) - max(a["y0"], b["y0"])
    inter = max(w, 0) * max(h, 0)
    area = lambda r: (r["x1"] - r["x0"]) * (r["y1"] - r["y0"])  # noqa: E731
    union = area(a) + area(b) - inter
    return inter / union if union > 0 else 0.0


def pepper_counts(rois: list[dict], truth: dict, min_iou: float) -> Counts | None:
    """The pepper detector's fruit (each RoI's `pepper_box`) against the visible true fruit of
    the frames with truth in the RoIs' recordings: matched one to one, best IoU first, a match
    needing IoU >= `min_iou`. tp: matched fruit, fp: detections matching none, fn: true fruit
    nothing matched. None without truth fruit boxes (a real trip, or truth read before them)."""
    recordings = {r["recording"] for r in rois}
    frames = {k: t["fruit_boxes"] for k, t in truth.items() if k[0] in recordings}
    if not frames or any(boxes is None for boxes in frames.values()):
        return None
    found: dict[tuple, list[dict]] = {}
    for r in rois:
        found.setdefault((r["recording"], r["stamp_ns"]), []).append(r["pepper_box"])
    tp = fp = fn = 0
    for key, true in frames.items():
        mine = found.pop(key, [])
        pairs = sorted(
            ((box_iou(d, t), i, j) for i, d in enumerate(mine) for j, t in enumerate(true)),
            reverse=True,
        )
        used_d, used_t = set(), set()
        for iou, i, j in pairs:
            if iou >= min_iou and i not in used_d and j not in used_t:
                used_d.add(i)
                used_t.add(j)
        tp += len(used_d)
        fp += len(mine) - len(used_d)
        fn += len(true) - len(used_t)
    fp += sum(len(v) for v in found.values())  # detections in frames with no truth row
    return Counts(tp, fp, fn)


# ------------------------------------------------------------------------------- metrics


def _summed(dets: list[dict], prefix: str, n: int) -> tuple[np.ndarray, ...]:
    sums = [np.zeros(n, np.int64) for _ in range(3)]
    for d in dets:
        if d[f"{prefix}_tp"] is not None:
            for s, c in zip(sums, ("tp", "fp", "fn"), strict=True):
                s += np.asarray(d[f"{prefix}_{c}"], np.int64)
    return tuple(sums)


def missed_fn(errors: list[dict]) -> int:
    """The missed targets' labelled peduncle pixels: false negatives at every threshold."""
    return sum(e.get("missed_positives") or 0 for e in errors)


def _curve_columns(
    kind: str, grid: np.ndarray, dets: list[dict], prefix: str, t: float, missed: int = 0
) -> dict:
    empty = {
        f"{kind}_{c}": None
        for c in (
            "precision",
            "recall",
            "f1",
            "best_f1",
            "best_threshold",
            "ap",
            "f1_at_operating",
            "precision_at_operating",
            "recall_at_operating",
            "positives",
        )
    }
    if not dets:
        return empty
    tp, fp, fn = _summed(dets, prefix, len(grid))
    curve = pr_curve(grid, tp, fp, fn + missed)
    precision, recall, f1 = at_threshold(curve, t)
    k = grid_index(grid, t)
    if tp[k] + fp[k] == 0:  # nothing detected there: no precision (1.000 once read as perfect)
        precision = None
    if not curve.positives:  # nothing labelled peduncle: recall, F1 and AP are undefined, not 0
        return {**empty, f"{kind}_precision_at_operating": precision, f"{kind}_positives": 0}
    return {
        f"{kind}_precision": curve.precision.tolist(),
        f"{kind}_recall": curve.recall.tolist(),
        f"{kind}_f1": curve.f1.tolist(),
        f"{kind}_best_f1": curve.best_f1,
        f"{kind}_best_threshold": curve.best_threshold,
        f"{kind}_ap": curve.average_precision,
        f"{kind}_f1_at_operating": f1,
        f"{kind}_precision_at_operating": precision,
        f"{kind}_recall_at_operating": recall,
        f"{kind}_positives": curve.positives,
    }


# metrics columns measured (a throughput), not computed: a rerun gives other values for the
# same figures, so whether a report is of the rows stored now leaves them out
MEASURED_COLUMNS = frozenset({"points_per_s"})


def evaluation_hash(cfg: PipelineConfig) -> str:
    """The evaluation settings metrics rows are scored with (the cut test, fruit matching, the
    bootstrap; not the split, a column of its own, nor the report's example count): a report
    or `trips` under other settings would describe figures they did not make."""
    facts = {k: v for k, v in asdict(cfg.evaluation).items() if k not in ("split", "examples")}
    return sha256_json(facts, 16)


def metrics_row(
    dets: list[dict],
    errors: list[dict],
    cultivar: str,
    split: str,
    model: dict[str, Any],
    pepper: Counts | None = None,
    truth: Mapping[tuple[str, int], Any] | None = None,
) -> dict:
    """The `metrics` row of one group of detections (one trip, model, cultivar, split). Raw
    figures "at operating" are at the rows' raw threshold, filtered ones at the model's filtered
    threshold (both chosen on validation; the raw one when there is no filtered one). `model`:
    the facts from its manifest (`_model_facts`); `truth`: the trip's, keyed by (recording,
    stamp), against which frames_without_truth is counted (None: not known)."""
    first = dets[0]
    grid = np.asarray(first["grid"], np.float64)
    t = float(first["threshold"])
    filtered_threshold = model.get("filtered_threshold")
    tf = t if filtered_threshold is None else float(filtered_threshold)
    points = [d for d in dets if d["n_points"] > 0]
    pixels = [d for d in dets if d["n_points"] == 0 and d["pixel_scores"] is not None]
    targets = [d for d in dets if d["is_target"]]
    score_s = sum(d["score_seconds"] for d in points)
    row: dict[str, Any] = {
        "cultivar": cultivar,
        "split": split,
        "model_kind": first["model_kind"],
        "model_version": first["model_version"],
        "train_frames": model.get("train_frames"),
        "frames": len({tuple(d[c] for c in FRAME) for d in dets}),
        "fruit_seen": len(dets),
        "targets": len(targets),
        "peduncles_found": sum(d["pose_position"] is not None for d in targets),
        "point_rois": len(points),
        "pixel_rois": len(pixels),
        "operating_threshold": t,
        "filtered_operating_threshold": filtered_threshold,
        "validation_f1": model.get("validation_f1"),
        "validation_filtered_f1": model.get("validation_filtered_f1"),
        "grid": grid.tolist(),
        **_curve_columns("raw", grid, points, "raw", t, missed_fn(errors)),
        **_curve_columns("filtered", grid, points, "filtered", tf, missed_fn(errors)),
        **_curve_columns("pixel", grid, pixels, "raw", t),
        "truth_targets": len(errors),
        "frames_without_truth": None
        if truth is None
        else len(
            {
                tuple(d[c] for c in FRAME)
                for d in dets
                if (d["recording"], d["stamp_ns"]) not in truth
            }
        ),
        # the pepper detector's fruit against the visible true fruit (the same for every model)
        "pepper_tp": None if pepper is None else pepper.tp,
        "pepper_fp": None if pepper is None else pepper.fp,
        "pepper_fn": None if pepper is None else pepper.fn,
        "pepper_precision": None if pepper is None else pepper.precision,
        "pepper_recall": None if pepper is None else pepper.recall,
        # no point scored (colour-only RoIs): no throughput, not 0
        "points_per_s": sum(d["n_points"] for d in points) / score_s if score_s else None,
        "detect_hashes": sorted({d["detect_hash"] for d in dets}),
    }
    for who, prefix in (("pose", ""), ("heuristic", "heuristic_")):
        for m in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg"):
            med, p90 = _quantiles(e[prefix + m] for e in errors)
            row[f"{who}_{m}_median"], row[f"{who}_{m}_p90"] = med, p90
        row[f"{who}_cut_success_rate"] = (
            float(np.mean([e[prefix + "cut_success"] for e in errors])) if errors else None
        )
    return row


def _model_facts(storage: Storage, model: str, version: str) -> dict[str, Any]:
    """What the metrics rows take from the model's manifest: its training frames, its filtered
    operating threshold and its validation F1s (nothing when the artefact is gone)."""
    try:
        path = detectors.resolve_ref(storage, f"{model}@{version}")
        manifest = artefacts.read_manifest(storage, path)
    except (LookupError, OSError, ValueError, KeyError):
        return {}
    v = manifest.get("validation", {})
    return {
        "train_frames": manifest.get("split", {}).get("train", {}).get("frames"),
        "filtered_threshold": v.get("filtered_threshold"),
        "validation_f1": v.get("f1"),
        "validation_filtered_f1": v.get("filtered_f1"),
    }


def _detection_problems(
    storage: Storage, trip: str, model: str, dets: list[dict], rois: list[dict], cfg: PipelineConfig
) -> list[str]:
    """Why the figures of these detections may not describe the data as it is: several model
    versions mixed in one trip, or recordings rebuilt since they were detected (their
    detect_hash is not the one detection would give them now, from the build hashes of the
    trip's `rois`)."""
    from .detect import detect_hash, operating_thresholds

    out = []
    versions = Counter(d["model_version"] for d in dets)
    if len(versions) > 1:
        out.append(
            f"trip {trip}, model {model}: detections of {len(versions)} model versions are mixed "
            f"({', '.join(f'{v}: {n} RoIs' for v, n in sorted(versions.items()))}): run detect "
            "again for the trip"
        )
    version = dets[0]["model_version"]
    latest = artefacts.resolve(storage, model)
    if latest is not None and latest.rsplit("/", 1)[-1] != version:  # retrained since
        out.append(
            f"trip {trip}, model {model}: these detections are of version {version}, the "
            f"latest is {latest.rsplit('/', 1)[-1]}: the figures are the older model's; run "
            "detect, then evaluate"
        )
    try:
        path = detectors.resolve_ref(storage, f"{model}@{version}")
    except (LookupError, OSError, ValueError, KeyError):
        out.append(
            f"trip {trip}, model {model}: version {version}, which made these detections, is "
            "no longer stored"
        )
        return out
    try:
        manifest = artefacts.read_manifest(storage, path)
    except ValueError as exc:  # stored, but its manifest does not read: not "deleted"
        out.append(
            f"trip {trip}, model {model}: version {version}, which made these detections, is "
            f"stored but its manifest {storage.location(f'{path}/{artefacts.MANIFEST}')} is "
            f"damaged {str(exc).rpartition('unreadable manifest ')[2]}: its validation "
            "thresholds and training data are unknown; train it again, then detect and evaluate"
        )
        return out
    try:  # the thresholds detect used, on its 0..1 scale: PFH-SVM's manifest holds a decision
        # value, and its raw one once made every PFH-SVM detection "rebuilt since" (sweep 12)
        thresholds = operating_thresholds(detectors.load(storage, f"{model}@{version}"), cfg)
    except ValueError as exc:  # ModelLoadError: files damaged or of another version
        out.append(f"trip {trip}, model {model}: version {version} does not load ({exc})")
        return out
    if cfg.evaluation.split == TEST:
        # held-out figures of bytes or frames the model learnt from (a trip renamed and
        # re-ingested, a models folder shared between storages, frames written out as images
        # and trained on): the split says test, the model saw them
        seen = learnt_from(storage, manifest, {d["recording_sha256"] for d in dets})
        overlap = sorted({d["recording"] for d in dets if d["recording_sha256"] in seen})
        if overlap:
            out.append(
                f"trip {trip}, model {model}: {len(overlap)} of the "
                f"{len({d['recording'] for d in dets})} test recording(s) were in this model's "
                f"training or validation data (the same bytes or frames: "
                f"{listed(overlap)}): these figures are not held out; train without them"
            )
    if changed := data_changed(storage, manifest):
        out.append(
            f"trip {trip}, model {model}: the model learnt from {len(changed)} recording(s) whose "
            f"rows have changed since ({listed(changed)}): train it again (then detect and evaluate) to score what the data says now"
        )
    built = {r["recording_sha256"]: r["build_hash"] for r in rois}
    stale = sorted(
        {
            d["recording"]
            for d in dets
            if d["model_version"] == version
            and d["recording_sha256"] in built
            and d["detect_hash"]
            != detect_hash(version, thresholds, cfg, built[d["recording_sha256"]])
        }
    )
    if stale:
        out.append(
            f"trip {trip}, model {model}: {len(stale)} recording(s) were rebuilt (or the filter "
            f"or pose config changed) since they were detected ({listed(stale)}): these figures are of the old detections; run detect, then evaluate"
        )
    return out


def _pepper_by_cultivar(rois: list[dict], truth: dict, iou: float) -> dict[str, Counts | None]:
    """`pepper_counts` of every cultivar of the RoIs, and of all together."""
    out = {ALL: pepper_counts(rois, truth, iou)}
    for c in sorted({r["cultivar"] for r in rois}):
        mine = {k: t for k, t in truth.items() if t["cultivar"] == c}
        out[c] = pepper_counts([r for r in rois if r["cultivar"] == c], mine, iou)
    return out


def _trip_rois(storage: Storage, split: str) -> dict[str, list[dict]]:
    """trip -> its RoIs' frames, pepper and RoI boxes, build hashes (of the split evaluated)."""
    cols = ["trip", "cultivar", "recording", "recording_sha256", "stamp_ns", "split"]
    cols += ["pepper_box", "roi_box", "build_hash"]
    out: dict[str, list[dict]] = {}
    for r in storage.read(ROIS, columns=cols).to_pylist():
        if split == ALL or r["split"] == split:
            out.setdefault(r["trip"], []).append(r)
    return out


def _recordings_without_rois(
    storage: Storage, split: str, frames: list[dict]
) -> dict[str, dict[str, str]]:
    """trip -> {recording: split} of the built recordings (of the split evaluated, of the stored
    `frames`) without a single RoI: the pepper detector found nothing in any of their frames."""
    if not storage.keys(SPLITS):
        return {}
    with_rois = {
        (r["trip"], r["recording"])
        for r in storage.read(ROIS, columns=["trip", "recording"]).to_pylist()
    }
    frames = {(r["trip"], r["recording"]) for r in frames}
    out: dict[str, dict[str, str]] = {}
    for r in storage.read(SPLITS, columns=["trip", "recording", "split"]).to_pylist():
        k = (r["trip"], r["recording"])
        if k in frames and k not in with_rois and (split == ALL or r["split"] == split):
            out.setdefault(r["trip"], {})[r["recording"]] = r["split"]
    return out


def metrics_key(trip: str, model: str, split: str) -> str:
    """The key of a (trip, model, split)'s metrics part, and of its pose errors' part."""
    return _key("metrics", trip, model, split)


def _evaluated(storage: Storage, flt: Any) -> set[tuple[str, str, str]]:
    """The (trip, model, split) of every stored metrics part (matching `flt`)."""
    if not storage.keys(METRICS):
        return set()
    rows = storage.read(METRICS, columns=["trip", "model", "split"], filter=flt).to_pylist()
    return {(r["trip"], r["model"], r["split"]) for r in rows}


def _drop(storage: Storage, trip: str, model: str, split: str) -> None:
    key = metrics_key(trip, model, split)
    storage.delete_key(METRICS, key)  # metrics first: never metrics without their pose errors
    storage.delete_key(POSE_ERRORS, key)


def drop_trip(storage: Storage, trip: str) -> int:
    """Remove every metrics and pose-errors part of `trip` (a trip left without recordings:
    all of them moved to other trips); how many (model, split) parts there were."""
    stale = _evaluated(storage, pc.field("trip") == trip)
    for t, model, split in stale:
        _drop(storage, t, model, split)
    return len(stale)


def evaluate(
    storage: Storage,
    cfg: PipelineConfig,
    trip: str | None = None,
    model: str | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> list[dict]:
    """Evaluate every (trip, model) of the detections dataset (or the ones asked for), each
    whole (all its cultivars); write their `metrics` and `pose_errors` parts; return the
    metrics rows. A cultivar with RoIs of the split but no detections of a model gets no row
    for it: `on_warning` hears of each."""
    from .catalog import stale_build_notes  # the catalog imports this module

    if not storage.keys(DETECTIONS):
        raise EvaluationError(f"no detections in {storage.root}: run detect first")
    flt = None
    for col, val in (("trip", trip), ("model", model)):
        if val is not None:
            e = pc.field(col) == val
            flt = e if flt is None else flt & e
    table = storage.read(DETECTIONS, columns=DETECTION_COLUMNS, filter=flt)
    groups: dict[tuple[str, str], list[dict]] = {}
    for d in table.to_pylist():
        groups.setdefault((d["trip"], d["model"]), []).append(d)
    split = cfg.evaluation.split
    # metrics of a (trip, model) with no detections left (its recordings moved to another trip,
    # or its detections were removed) would go on being reported: drop them
    for trip_name, model_name, its_split in _evaluated(storage, flt):
        if (trip_name, model_name) not in groups:
            _drop(storage, trip_name, model_name, its_split)
    if not groups:
        have = storage.read(DETECTIONS, columns=["trip", "model"]).to_pylist()
        asked = " and ".join(f"{k} {v!r}" for k, v in (("trip", trip), ("model", model)) if v)
        raise EvaluationError(
            f"no detections of {asked} in {storage.root} (models with detections: "
            f"{', '.join(sorted({r['model'] for r in have})) or 'none'}; trips: "
            f"{', '.join(sorted({r['trip'] for r in have})) or 'none'}): run detect first"
        )
    rois = _trip_rois(storage, split)
    # read once: a season's frames, four columns
    frames = storage.read(
        FRAMES, columns=["trip", "recording", "stamp_ns", "recording_sha256"]
    ).to_pylist()
    without_rois = _recordings_without_rois(storage, split, frames)
    home = {r["recording_sha256"]: r["trip"] for r in frames}  # one frames part per bytes
    frames_of: dict[str, set[tuple[str, int]]] = {}
    for r in frames:
        frames_of.setdefault(r["trip"], set()).add((r["recording"], r["stamp_ns"]))
    truths: dict[str, dict] = {}
    peppers: dict[str, dict[str, Counts | None]] = {}
    out = []
    for (trip_name, model_name), dets in sorted(groups.items()):
        if split != ALL:
            dets = [d for d in dets if d["split"] == split]
        # detections of bytes no longer stored (replaced by a re-export or another recording
        # under the name; a whole build removes them): their frames are gone, never counted
        orphans = sorted({d["recording"] for d in dets if d["recording_sha256"] not in home})
        # or moved to another trip since (the same bytes ingested there): once scored here,
        # the warning blaming the truth's coverage (sweep 14, V7)
        moved = sorted(
            {
                f"{d['recording']} (now in {home[d['recording_sha256']]})"
                for d in dets
                if home.get(d["recording_sha256"], trip_name) != trip_name
            }
        )
        for what, gone in (("are no longer stored", orphans), ("moved to another trip", moved)):
            if gone and on_warning:
                on_warning(
                    f"trip {trip_name}, model {model_name}: detections of {len(gone)} "
                    f"recording(s) whose frames {what} ({listed(gone)}): not scored; a build of the whole storage removes them"
                )
        dets = [d for d in dets if home.get(d["recording_sha256"]) == trip_name]
        key = metrics_key(trip_name, model_name, split)
        if not dets:
            # nothing of this split (any more): drop what an earlier evaluation wrote
            _drop(storage, trip_name, model_name, split)
            continue
        if len({tuple(d["grid"]) for d in dets}) > 1:  # counts over different thresholds
            raise EvaluationError(
                f"detections of {model_name} on trip {trip_name} come from different model "
                "versions or detection configs: run detect again for the trip"
            )
        dets.sort(key=lambda d: (d["recording"], d["stamp_ns"], d["pepper_index"]))
        trip_rois = rois.get(trip_name, [])
        for problem in _detection_problems(storage, trip_name, model_name, dets, trip_rois, cfg):
            if on_warning:
                on_warning(problem)
        if trip_name not in truths:  # the same for every model of the trip: read once
            if on_warning and (why := stale_build_notes(storage, cfg, trip_name).get(trip_name)):
                on_warning(why)
            truths[trip_name] = _current_truth(
                storage, trip_name, frames_of.get(trip_name, set()), on_warning
            )
            peppers[trip_name] = _pepper_by_cultivar(
                rois.get(trip_name, []), truths[trip_name], cfg.evaluation.fruit_match_iou
            )
        truth, pepper = truths[trip_name], peppers[trip_name]
        fruit = trip_rois
        with_truth = {d["cultivar"] for d in dets if (d["recording"], d["stamp_ns"]) in truth}
        without = sorted({d["cultivar"] for d in dets} - with_truth)
        if with_truth and without and on_warning:  # the all row's cuts would be theirs alone
            on_warning(
                f"trip {trip_name}, model {model_name}: ground truth covers cultivar(s) "
                f"{', '.join(sorted(with_truth))} only, not {', '.join(without)}: the pose "
                "errors and cut success of every cultivar together are those of the first alone"
            )
        # frames of a covered cultivar without truth (a late recording evaluated without its
        # truth, a truth part lost) once left the cut figures unsaid (sweep 22, D1)
        lacking = {
            (d["recording"], d["stamp_ns"])
            for d in dets
            if (d["recording"], d["stamp_ns"]) not in truth and d["cultivar"] in with_truth
        }
        if lacking and on_warning:
            n, lacking = len(lacking), sorted({r for r, _ in lacking})
            on_warning(
                f"trip {trip_name}, model {model_name}: {n} frame(s) of {len(lacking)} "
                f"recording(s) have no ground truth ({listed(lacking)}): pose errors and cut "
                "success leave them out; evaluate --ground-truth with their truth to count them"
            )
        # a recording the pepper detector found no fruit in has no RoI and no detection: its
        # targets are missed too (once left out of the figures, sweep 12)
        model_cultivar = detectors.ModelName.parse(model_name).cultivar
        covered = {d["cultivar"] for d in dets} | {model_cultivar}  # of this model's rows
        empty = {
            r: s
            for r, s in without_rois.get(trip_name, {}).items()
            if any(
                k[0] == r and (ALL in covered or t["cultivar"] in covered) for k, t in truth.items()
            )
        }
        for r in sorted(empty):
            if on_warning:
                on_warning(
                    f"trip {trip_name}, model {model_name}: recording {r} has no RoI (the "
                    "pepper detector found no fruit in any of its frames): its targets count "
                    "as missed"
                )
        missed = missed_targets(dets, truth, empty)
        positives = labelled_positives(storage, trip_name, missed, fruit)
        errors = pose_error_rows(dets, truth, cfg, positives, empty)
        facts = _model_facts(storage, model_name, dets[0]["model_version"])
        rows = [metrics_row(dets, errors, ALL, split, facts, pepper.get(ALL), truth)]
        detected = {d["cultivar"] for d in dets}
        # a cultivar model is not expected on the others' RoIs (said as "colour-only frames ...
        # or detect not run", sweep 23, E6)
        expected = [r for r in fruit if model_cultivar in (ALL, r["cultivar"])]
        unscored = Counter(r["cultivar"] for r in expected if r["cultivar"] not in detected)
        for c, n in sorted(unscored.items()):
            if on_warning:
                on_warning(
                    f"trip {trip_name}, model {model_name}: cultivar {c} has {n} RoI(s) of the "
                    f"{split} split but no detections (colour-only frames for a point detector, "
                    "or detect not run for them): no metrics row for it"
                )
        for c in sorted(detected):
            mine = [d for d in dets if d["cultivar"] == c]
            theirs = [e for e in errors if e["cultivar"] == c]
            rows.append(metrics_row(mine, theirs, c, split, facts, pepper.get(c), truth))
        # pose errors first: a metrics part (what `trips` and the report take as "evaluated")
        # is then never there without its pose errors, even after an interrupted run
        storage.replace(POSE_ERRORS, key, errors, trip=trip_name, model=model_name)
        digest = evaluation_hash(cfg)
        for r in rows:
            r["evaluation_hash"] = digest
        storage.replace(METRICS, key, rows, trip=trip_name, model=model_name)
        out += [{"trip": trip_name, "model": model_name, **r} for r in rows]
    return out


# ------------------------------------------------------------------------------- intervals

# a frame, the bootstrap's unit (its RoIs move together): names repeat across cultivars (two
# teams' img01.png in one trip; every image has stamp 0), so the cultivar is part of it
FRAME = ("cultivar", "recording", "stamp_ns")


def frame_counts(
    dets: list[dict],
    prefix: str,
    frames: list[tuple],
    threshold: float | None = None,
    pixels: bool = False,
) -> np.ndarray:
    """(n_frames, 3) summed tp, fp, fn of each frame's point RoIs (`pixels`: its colour-only
    RoIs, pixel counts) at the grid threshold nearest `threshold` (default: the rows' raw
    operating threshold); a frame without such RoIs counts nothing."""
    index = {f: i for i, f in enumerate(frames)}
    out = np.zeros((len(frames), 3), np.int64)
    for d in dets:
        # a colour-only RoI has pixel counts in raw_* and no filtered ones (no points)
        mine = d["filtered_tp"] is None if pixels else d["n_points"] > 0
        if not mine or d[f"{prefix}_tp"] is None:
            continue
        i = index.get(tuple(d[c] for c in FRAME))
        if i is None:  # a frame the caller leaves out (a comparison over common frames)
            continue
        t = d["threshold"] if threshold is None else threshold
        k = grid_index(d["grid"], t)
        out[i] += [d[f"{prefix}_{c}"][k] for c in ("tp", "fp", "fn")]
    return out


def frame_missed(errors: list[dict], frames: list[tuple]) -> np.ndarray:
    """(n_frames,) the missed targets' labelled peduncle pixels per frame (false negatives)."""
    index = {f: i for i, f in enumerate(frames)}
    out = np.zeros(len(frames), np.int64)
    for e in errors:
        i = index.get(tuple(e[c] for c in FRAME))
        if i is not None:
            out[i] += e.get("missed_positives") or 0
    return out


def frame_cuts(errors: list[dict], frames: list[tuple], who: str = "") -> np.ndarray:
    """(n_frames, 2) successful cuts and target fruit with truth, per frame."""
    index = {f: i for i, f in enumerate(frames)}
    out = np.zeros((len(frames), 2), np.int64)
    for e in errors:
        i = index.get(tuple(e[c] for c in FRAME))
        if i is not None:
            out[i] += [bool(e[f"{who}cut_success"]), 1]
    return out


def _rate(c: np.ndarray) -> np.ndarray:
    return np.divide(c[..., 0], c[..., 1], out=np.zeros(c.shape[:-1]), where=c[..., 1] > 0)


def estimates(
    by_model: dict[str, tuple[list[dict], list[dict]]],
    cfg: PipelineConfig,
    filtered_thresholds: dict[str, float | None] | None = None,
) -> tuple[dict[str, dict], dict[str, dict]]:
    """Headline figures with 95% bootstrap intervals over frames, per model, and the paired
    differences between models (the same frame resamples for both).

    `by_model`: model -> (its detection rows, its pose-error rows), all of one trip, split and
    cultivar group. F1s are at the model's operating thresholds (chosen on validation: the raw
    one stored in the rows, the filtered one in `filtered_thresholds`, else the raw one), pooled
    over the point RoIs of the resampled frames; cut success is over their target fruit with
    truth. Each model's figures are over the frames it has rows of; a pair's difference over the
    frames both have (`frames` in each figure's entry). Returns (per model, per "A vs B" pair)."""
    filtered_thresholds = filtered_thresholds or {}
    frames_of = {m: _frames_of(rows) for m, rows in by_model.items()}
    if not any(frames_of.values()):
        return {}, {}
    figures, samples = {}, {}
    for model, rows in by_model.items():
        figures[model], samples[model] = _estimate(
            rows, frames_of[model], cfg, filtered_thresholds.get(model)
        )
    pairs = {}
    for a, b in itertools.combinations(sorted(by_model), 2):
        fa, fb, sa, sb = figures[a], figures[b], samples[a], samples[b]
        common = frames_of[a] if frames_of[a] == frames_of[b] else None
        if common is None:
            # a model run on some of the frames only (`detect --cultivar`): compared over the
            # frames both were run on, never with the other's missing frames as nothing found
            common = sorted(set(frames_of[a]) & set(frames_of[b]))
            if not common:
                continue
            fa, sa = _estimate(by_model[a], common, cfg, filtered_thresholds.get(a))
            fb, sb = _estimate(by_model[b], common, cfg, filtered_thresholds.get(b))
        pair = {}
        for name in ("f1_raw", "f1_filtered", "f1_pixel", "cut_success"):
            if name not in sa or name not in sb:
                continue
            lo, hi = ci95(sa[name] - sb[name])
            pair[name] = {
                "difference": fa[name] - fb[name],
                "ci95": [lo, hi],
                "frames": len(common),
                "verdict": f"{a} beats {b}"
                if lo > 0
                else f"{b} beats {a}"
                if hi < 0
                else "no clear difference on this trip",
            }
        pairs[f"{a} vs {b}"] = pair
    return figures, pairs


def _frames_of(rows: tuple[list[dict], list[dict]]) -> list[tuple]:
    """The frames (FRAME keys) a model's detection and pose-error rows are of, sorted."""
    return sorted({tuple(r[c] for c in FRAME) for part in rows for r in part})


def _estimate(
    rows: tuple[list[dict], list[dict]],
    frames: list[tuple],
    cfg: PipelineConfig,
    filtered_threshold: float | None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """One model's figures over `frames` with their intervals, and the bootstrap samples of
    each figure (the same frame resamples for every model of as many frames: what makes the
    differences paired)."""
    dets, errors = rows
    n_boot = cfg.evaluation.bootstrap_samples if frames else 0
    idx = bootstrap_samples(max(len(frames), 1), n_boot, cfg.evaluation.seed)
    missed = np.stack([np.zeros(len(frames), np.int64)] * 2 + [frame_missed(errors, frames)], 1)
    per = {
        "f1_raw": (frame_counts(dets, "raw", frames) + missed, f1_of_counts),
        "f1_filtered": (
            frame_counts(dets, "filtered", frames, filtered_threshold) + missed,
            f1_of_counts,
        ),
        "f1_pixel": (frame_counts(dets, "raw", frames, pixels=True), f1_of_counts),
        "cut_success": (frame_cuts(errors, frames), _rate),
        "heuristic_cut_success": (frame_cuts(errors, frames, "heuristic_"), _rate),
    }
    out, samples = {"bootstrap_frames": len(frames)}, {}
    for name, (c, stat) in per.items():
        # no truth to cut against, or no labelled peduncle pixel: nothing to say
        if not c[:, 1].any() if name.endswith("cut_success") else not c[:, [0, 2]].any():
            out[name] = out[f"{name}_ci95"] = None
            continue
        samples[name] = stat(c[idx].sum(axis=1))
        out[name] = float(stat(c.sum(axis=0)))
        out[f"{name}_ci95"] = list(ci95(samples[name]))
    return out, samples
