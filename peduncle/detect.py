"""Batch detection: score a trip's RoIs with a trained detector, filter (5 steps), cutting pose.

Every detector (`peduncle.detectors`) goes through the same filter code (`peduncle.filtering`):
a pixel detector (MiniInception, the colour-only baseline) scores the RoI's colour crop and its
pixels' scores are read off at the RoI's points; PFH-SVM scores the points' 36-dim features.
Scores are on a 0..1 scale for all (the SVM's decision value through a sigmoid, a monotone map
that leaves PR curves and rankings unchanged), so one threshold grid serves all.

Poses are computed in the camera frame and also carried into the robot's world / base frame
through the frame's world <- camera transform as ingest stored it (`frames`), with both frame ids.

Incremental like build: one `detections` part per (recording, model), carrying a `detect_hash`
of the model version, the filter/pose config and the RoI part's build hash.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import detectors
from .codecs import CodecError, decode_png
from .config import PipelineConfig
from .datasets import DETECTIONS, FRAMES, POINTS, ROIS
from .filtering import filter_curve, filter_peduncle
from .geometry import Box3D, fruit_top
from .hashing import sha256_json, sha256_text
from .method import STEPS
from .metrics import POSITIVE, Counts, counts
from .pose import (
    Pose,
    TransformError,
    WorldTransform,
    cutting_pose,
    heuristic_pose,
    in_frame,
    world_transform,
)
from .schema import table_rows
from .storage import Storage, partition_filter

# 2: the old rule at the estimated fruit top, not the visible centre; 3: labelled peduncle pixels
# without depth count as false negatives; 4: the pose in the world frame and the frame ids;
# 5: colour-only pixel counts per frame (each pixel once, the peduncle outside every RoI missed)
DETECT_VERSION = 5


class DetectError(RuntimeError):
    pass


@dataclass
class DetectSummary:
    model: str
    parts_built: int = 0
    parts_up_to_date: int = 0
    rois: int = 0
    points: int = 0
    poses: int = 0
    score_seconds: float = 0.0
    filter_seconds: float = 0.0
    without_depth: int = 0  # RoIs a point detector cannot score (colour-only frames): no row
    recordings_without_depth: int = 0  # of them, whole recordings (passed over, never "to do")
    # labelled peduncle pixels of colour-only frames without any RoI, counted as false negatives
    # of their recording's first RoI (said by the command line)
    positives_without_roi: int = 0
    errors: list[str] = field(default_factory=list)
    damaged_rewritten: int = 0  # detections parts that did not read, written again
    damaged_left: list[str] = field(default_factory=list)  # another model's: still damaged
    warnings: list[str] = field(default_factory=list)  # of the plan: `DetectPlan.warnings`

    @property
    def points_per_s(self) -> float:
        return self.points / self.score_seconds if self.score_seconds else 0.0


def threshold_grid(cfg: PipelineConfig, thresholds: tuple[float, ...] = ()) -> np.ndarray:
    """The grid for PR curves: n values over the 0..1 score scale, plus the model's operating
    `thresholds` (so figures at them are exact, not at the nearest grid value: a threshold of
    0.002 would otherwise be scored as 0, "everything is peduncle")."""
    return np.union1d(np.linspace(0.0, 1.0, cfg.filter.threshold_grid_size), thresholds)


def operating_thresholds(model: detectors.Detector, cfg: PipelineConfig) -> tuple[float, float]:
    """(raw, filtered) operating thresholds on the 0..1 scale: the model's, chosen on validation
    (the filtered one through the filter), else the raw one, else the config's."""
    raw = cfg.filter.threshold if model.threshold is None else float(model.threshold)
    filtered = model.filtered_threshold
    return raw, raw if filtered is None else float(filtered)


def box3d(roi: dict) -> Box3D | None:
    if roi.get("box3d_centre") is None:
        return None
    return Box3D(
        np.asarray(roi["box3d_centre"]),
        np.asarray(roi["box3d_axes"]).reshape(3, 3),
        np.asarray(roi["box3d_half_extents"]),
    )


def _pose_lists(p: Pose | None, prefix: str) -> dict:
    if p is None:
        return {f"{prefix}_position": None, f"{prefix}_axis": None, f"{prefix}_quaternion": None}
    return {
        f"{prefix}_position": p.position.tolist(),
        f"{prefix}_axis": p.axis.tolist(),
        f"{prefix}_quaternion": p.quaternion.tolist(),
    }


def frame_transforms(storage: Storage, recording_sha256: str) -> dict[int, dict]:
    """A frames part's frame ids and world <- camera transforms by stamp (no image columns)."""
    cols = [
        "recording",
        "stamp_ns",
        "frame_id",
        "world_frame",
        "world_from_camera_rotation",
        "world_from_camera_translation",
    ]
    return {f["stamp_ns"]: f for f in storage.read_key(FRAMES, recording_sha256, cols).to_pylist()}


def _counts_lists(prefix: str, cs: list[Counts] | None) -> dict:
    if cs is None:
        return {f"{prefix}_tp": None, f"{prefix}_fp": None, f"{prefix}_fn": None}
    return {
        f"{prefix}_tp": [c.tp for c in cs],
        f"{prefix}_fp": [c.fp for c in cs],
        f"{prefix}_fn": [c.fn for c in cs],
    }


# what every detection reads of a `points` row (a detector's spec names what it adds)
POINT_BASE = ("stamp_ns", "pepper_index", "xyz", "pixel_row", "pixel_col", "is_pepper", "label")


def point_key(row: dict) -> tuple[int, int]:
    """What joins a RoI to its points row (within a recording)."""
    return row["stamp_ns"], row["pepper_index"]


def read_points(storage: Storage, recording_sha256: str, kind: str) -> dict[tuple, dict]:
    """A recording's points rows for a detector of `kind`, by (stamp_ns, pepper_index): only
    the columns it reads, list columns as numpy arrays."""
    cols = [*POINT_BASE, *detectors.get(kind).point_columns]
    table = storage.read_key(POINTS, recording_sha256, cols)
    lists = tuple(f.name for f in table.schema if pa.types.is_list(f.type))
    return {point_key(p): p for p in table_rows(table, lists)}


def point_arrays(p: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A `points` row's xyz (n, 3), pepper verdicts and labels (zeros when unlabelled)."""
    xyz = np.asarray(p["xyz"], np.float32).reshape(-1, 3)
    labels = np.asarray(p["label"]) if p["label"] is not None else np.zeros(len(xyz), np.uint8)
    return xyz, np.asarray(p["is_pepper"], bool), labels


def depthless_positives(roi: dict, point_labels: np.ndarray) -> int:
    """The RoI's labelled peduncle pixels that have no point (no depth): the robot cannot cut
    what it cannot locate, so they are false negatives at every threshold, never positives."""
    if not roi.get("labels_crop"):
        return 0
    crop = decode_png(roi["labels_crop"], np.uint8, "labels")
    return max(0, int((crop == POSITIVE).sum()) - int((point_labels == POSITIVE).sum()))


def _missed(cs: list[Counts], fn: int) -> list[Counts]:
    return [Counts(c.tp, c.fp, c.fn + fn) for c in cs] if fn else cs


def frame_pixel_counts(
    boxes: list[dict], scores: list[np.ndarray], labels: np.ndarray, grid: np.ndarray
) -> list[list[Counts]]:
    """The pixel counts of one frame's colour-only RoIs (`boxes`: their `roi_box`, `scores`:
    their pixel scores) against the frame's labels, at every grid threshold, so that summing the
    RoIs counts each labelled pixel of the frame once: a pixel inside several RoIs belongs to
    the first and takes the highest of their scores (the frame's verdict on it); the labelled
    peduncle pixels outside every RoI (a fruit that got no RoI, a stalk reaching past its RoI)
    are false negatives of the first RoI at every threshold."""
    best = np.full(labels.shape, -np.inf, np.float32)
    owner = np.full(labels.shape, -1, np.int32)
    for i, (b, s) in enumerate(zip(boxes, scores, strict=True)):
        win = np.s_[b["y0"] : b["y1"], b["x0"] : b["x1"]]
        np.maximum(best[win], s, out=best[win])
        mine = owner[win]
        mine[mine < 0] = i
    outside = int(((owner < 0) & (labels == POSITIVE)).sum())
    out = []
    for i in range(len(boxes)):
        m = owner == i
        cs = [counts(best[m] >= t, labels[m]) for t in grid]
        out.append(_missed(cs, outside) if i == 0 else cs)
    return out


def detect_roi(
    roi: dict,
    p: dict | None,
    scores: np.ndarray | None,
    pixel_scores: np.ndarray | None,
    threshold: float,
    grid: np.ndarray,
    cfg: PipelineConfig,
    world: WorldTransform | None = None,
    pixel_counts: list[Counts] | None = None,
) -> dict:
    """Filter, curve and poses of one scored RoI, as the detections row's fields; the cutting
    pose also in the world frame when the frame's `world` transform is known. A colour-only
    RoI's counts are `pixel_counts` where the frame's (`frame_pixel_counts`), else its crop's."""
    t0 = time.perf_counter()
    box = box3d(roi)
    up = np.asarray(roi["up"])
    heuristic = (
        heuristic_pose(
            fruit_top(box, cfg.pose.heuristic_push_radii), up, cfg.pose.heuristic_height_m
        )
        if box is not None
        else None
    )
    out = {
        "n_points": 0,
        "point_scores": None,
        "point_stage": None,
        "pixel_scores": None,
        "cluster_size": 0,
        "depthless_positives": None,
        **_pose_lists(None, "pose"),
        **_pose_lists(heuristic, "heuristic"),
        **_pose_lists(None, "world_pose"),
    }
    survivors = dict.fromkeys(STEPS, 0)
    if p is not None and scores is not None:
        xyz, is_pepper, labels = point_arrays(p)
        result = filter_peduncle(xyz, scores, is_pepper, box, cfg.filter, threshold)
        stage = np.zeros(len(xyz), np.uint8)
        for i, name in enumerate(STEPS):
            stage[result.kept[name]] = i + 1
        survivors = result.counts
        curve = filter_curve(xyz, scores, is_pepper, box, labels, grid, cfg.filter)
        pose = cutting_pose(xyz[result.cluster], up, box.centre if box is not None else None)
        depthless = depthless_positives(roi, labels)
        out.update(
            n_points=len(xyz),
            point_scores=scores,
            point_stage=stage,
            cluster_size=len(result.cluster),
            depthless_positives=depthless,
            **_pose_lists(pose, "pose"),
            **_pose_lists(
                in_frame(pose, world.rotation, world.translation)
                if pose is not None and world is not None
                else None,
                "world_pose",
            ),
            **_counts_lists("raw", _missed(curve.raw, depthless)),
            **_counts_lists("filtered", _missed(curve.filtered, depthless)),
        )
    else:
        labels = (
            decode_png(roi["labels_crop"], np.uint8, "labels") if roi.get("labels_crop") else None
        )
        raw = None
        if pixel_scores is not None:
            survivors["threshold"] = int((pixel_scores >= threshold).sum())
            out["pixel_scores"] = pixel_scores.ravel()
            if pixel_counts is not None:
                raw = pixel_counts
            elif labels is not None:
                raw = [counts(pixel_scores >= t, labels) for t in grid]
        out.update(
            **_counts_lists("raw", raw or [Counts(0, 0, 0)] * len(grid)),
            **_counts_lists("filtered", None),
        )
    out["survivors"] = survivors
    out["filter_seconds"] = time.perf_counter() - t0
    return out


def detect_hash(
    model_version: str, thresholds: tuple[float, float], cfg: PipelineConfig, build_hash: str
) -> str:
    facts = {
        "v": DETECT_VERSION,
        "model": model_version,
        "thresholds": list(thresholds),
        "filter": asdict(cfg.filter),
        "pose": asdict(cfg.pose),
        "build": build_hash,
    }
    return sha256_json(facts, 16)


def part_key(recording_sha256: str, model_name: str) -> str:
    return sha256_text(f"{recording_sha256}/{model_name}", 32)


@dataclass
class DetectPlan:
    """What a detection run will do: small and JSON-able, so a flow can hand it to its tasks."""

    model: str  # name@version
    todo: list[dict]  # RoI parts: cultivar, trip, recording, recording_sha256, build_hash
    up_to_date: int
    # detections parts that do not read: their recordings are in `todo`, and a run of every
    # model they hold rewrites them (`detect` warns of the ones left)
    damaged: list[str] = field(default_factory=list)
    without_depth: int = 0  # recordings without depth a model of 3D points cannot score
    warnings: list[str] = field(default_factory=list)


def feature_mismatch(model: detectors.Detector, cfg: PipelineConfig) -> str | None:
    """Why a model's scores would be of other features than it learnt (the configuration's
    feature settings, which build and detect compute points' features with, differ from those
    it was trained with, saved beside it), or None. Once said by evaluate only (sweep 12, T8)."""
    features = getattr(model, "features", None)
    if features is None:
        return None  # a model of pixels
    trained, now = asdict(features), asdict(cfg.features)
    diff = [
        f"{k} {trained[k]} vs {now[k]}"
        for k in sorted(now)
        if k in trained and trained[k] != now[k]
    ]
    if not diff:
        return None
    return (
        f"model {model.manifest.get('name')} was trained on features with other settings than this "
        f"configuration's ({'; '.join(diff)}: trained vs now): the points' features are not "
        "those it learnt; build and detect with its settings (--set features.X=...), or retrain"
    )


@functools.lru_cache(maxsize=8)
def _load_version(root: str, ref: str) -> detectors.Detector:
    return detectors.load(Storage(root), ref)


def load_model(storage: Storage, ref: str) -> detectors.Detector:
    """A stored detector; a `name@version` is immutable (a content hash), so it is loaded once
    per process (planning and every recording's task reuse it)."""
    try:
        return _load_version(storage.root, ref) if "@" in ref else detectors.load(storage, ref)
    except (LookupError, ValueError, OSError) as exc:
        raise DetectError(f"model {ref}: {exc}") from exc


def plan_detect(
    storage: Storage,
    ref: str,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str | None = None,
    trip: str | None = None,
    warn: bool = True,
) -> DetectPlan:
    """Resolve the model and list the recordings whose detections are missing or stale.
    `warn`: judge what its scores would be of (`DetectPlan.warnings`; the catalog, planning
    every model, does without)."""
    model = load_model(storage, ref)
    name, version = model.manifest["name"], model.manifest["version"]
    thresholds = operating_thresholds(model, cfg)
    # a cultivar model scores its cultivar's recordings where the trip has some, unless told
    # otherwise (it once scored every cultivar's, its figures on the other cultivars' pages); on
    # a trip without them it scores the trip (a simulation-trained model on real frames)
    own = detectors.model_cultivar(name)
    if cultivar is None and own:
        if storage.read(ROIS, ["trip"], filter=partition_filter(own, trip)).num_rows:
            cultivar = own
    cols = ["cultivar", "trip", "recording", "recording_sha256", "build_hash"]
    index = storage.read(
        ROIS, columns=[*cols, "pepper_points"], filter=partition_filter(cultivar, trip)
    ).to_pylist()
    if not index:
        from .build import built_without_rois, frame_parts

        if built_without_rois(storage, frame_parts(storage, cultivar, trip)):
            raise DetectError(
                f"no RoIs to detect in {storage.root}"
                + (f" (trip {trip})" if trip else "")
                + ": its recordings are built, and the pepper detector found no fruit in them"
            )
        if (
            cultivar
            and storage.read(
                FRAMES, columns=["cultivar"], filter=partition_filter(cultivar, trip)
            ).num_rows
            == 0
        ):
            raise DetectError(
                f"no {cultivar} recording to detect in {storage.root}"
                + (f" (trip {trip})" if trip else "")
            )
        raise DetectError(f"no RoIs to detect in {storage.root}: run build first")
    parts, with_depth = {}, set()
    for r in index:
        parts.setdefault(r["recording_sha256"], {c: r[c] for c in cols})
        if r["pepper_points"] is not None:
            with_depth.add(r["recording_sha256"])
    without_depth = 0
    if detectors.get(model.manifest["kind"]).needs_depth:
        # a recording without depth (colour images) has nothing such a model scores: no part
        # is written for it, so once it was "to detect" at every run, and stale in `trips`
        without_depth = len(set(parts) - with_depth)
        parts = {k: p for k, p in parts.items() if k in with_depth}
    # a damaged detections part is detected again (its key's file is replaced), not a stop
    table, damaged = storage.read_readable(
        DETECTIONS, columns=["recording_sha256", "model", "detect_hash"]
    )
    done = {(r["recording_sha256"], r["model"]): r["detect_hash"] for r in table.to_pylist()}
    todo = [
        p
        for k, p in parts.items()
        if done.get((k, name)) != detect_hash(version, thresholds, cfg, p["build_hash"])
    ]
    todo.sort(key=lambda p: (p["cultivar"], p["trip"], p["recording"]))
    warnings = []
    if warn:
        from .catalog import stale_build_notes  # the catalog imports this module

        trips = {p["trip"] for p in parts.values()}
        notes = stale_build_notes(storage, cfg, trip, "its scores are")
        notes = [n for t, n in sorted(notes.items()) if t in trips]
        warnings = [w for w in (feature_mismatch(model, cfg), *notes) if w]
    return DetectPlan(
        f"{name}@{version}", todo, len(parts) - len(todo), damaged, without_depth, warnings
    )


def pixel_counts_by_frame(
    frames: list[dict], rois: list[dict], pixel_scores: dict[tuple, np.ndarray], grid: np.ndarray
) -> dict:
    """RoI key -> its pixel counts (`frame_pixel_counts`) for the RoIs of one recording's
    labelled colour-only frames (`frames`: its rows' ``stamp_ns`` and ``labels``; a frame is
    colour-only when none of its RoIs has depth; `pixel_scores` holds the RoIs scored per
    pixel). In a recording without depth, the labelled peduncle pixels of the labelled frames
    that have no RoI at all are false negatives too, of the recording's first RoI (no row of
    their own to count them in; the bootstrap then resamples them with that RoI's frame), and
    their number is under the key None. A frame with depth keeps per-RoI counts: its missed
    fruit are counted from the truth."""
    with_depth = {r["stamp_ns"] for r in rois if r.get("pepper_points") is not None}
    mine: dict[int, list[dict]] = {}
    for r in rois:
        if point_key(r) in pixel_scores and r["stamp_ns"] not in with_depth:
            mine.setdefault(r["stamp_ns"], []).append(r)
    if not mine:
        return {}
    out: dict = {None: 0}
    for f in frames:
        if f["labels"] is None or f["stamp_ns"] in with_depth:
            continue
        labels = decode_png(f["labels"], np.uint8, f"labels of frame {f['stamp_ns']}")
        group = mine.get(f["stamp_ns"])
        if group is None:
            if not with_depth:
                out[None] += int((labels == POSITIVE).sum())
            continue
        boxes = [r["roi_box"] for r in group]
        scores = [
            pixel_scores[point_key(r)].reshape(b["y1"] - b["y0"], b["x1"] - b["x0"])
            for r, b in zip(group, boxes, strict=True)
        ]
        for r, cs in zip(group, frame_pixel_counts(boxes, scores, labels, grid), strict=True):
            out[point_key(r)] = cs
    first = min((k for k in out if k is not None), default=None)
    if first is not None:
        out[first] = _missed(out[first], out[None])
    return out


def frame_labels(storage: Storage, flt: pc.Expression) -> dict[str, list[dict]]:
    """recording_sha256 -> its frames' ``stamp_ns`` and ``labels`` (the frames `flt` selects)."""
    out: dict[str, list[dict]] = {}
    for f in storage.read(
        FRAMES, columns=["recording_sha256", "stamp_ns", "labels"], filter=flt
    ).to_pylist():
        out.setdefault(f["recording_sha256"], []).append(f)
    return out


def detect_part(
    storage: Storage,
    cfg: PipelineConfig,
    plan: DetectPlan,
    part: dict,
    model=None,
    on_roi: Callable[[int, int], None] | None = None,
) -> DetectSummary:
    """Score, filter and pose one recording's RoIs; replace its detections part."""
    model = model or load_model(storage, plan.model)
    name, version = model.manifest["name"], model.manifest["version"]
    spec = detectors.get(model.kind)
    thresholds = operating_thresholds(model, cfg)
    raw_threshold, threshold = thresholds  # the filter and the pose run at the filtered one
    grid = threshold_grid(cfg, thresholds)
    config_json = json.dumps(
        {"filter": asdict(cfg.filter), "pose": asdict(cfg.pose)}, sort_keys=True
    )
    dh = detect_hash(version, thresholds, cfg, part["build_hash"])
    key = part["recording_sha256"]
    out = DetectSummary(model=plan.model)
    rois = sorted(  # each part read alone: reading by filter opens every part's footer
        storage.read_key(ROIS, key).to_pylist(),
        key=lambda r: (r["stamp_ns"], r["pepper_index"]),
    )
    points = read_points(storage, key, model.kind)
    lost = [r for r in rois if r["pepper_points"] is not None and point_key(r) not in points]
    if lost:  # a RoI with depth has a points row: without it a point detector scores nothing
        out.errors.append(
            f"{part['recording']}: {len(lost)} of {len(rois)} RoIs have depth but no points rows "
            "(the points part is missing or from another build): run build, then detect again"
        )
        return out
    frames = frame_transforms(storage, key)
    try:
        worlds = {ns: world_transform(f) for ns, f in frames.items()}
        scores = model.score(rois, points)
    except (detectors.ScoringError, CodecError, TransformError) as exc:
        out.errors.append(str(exc))
        return out
    try:
        columns = ["stamp_ns", "labels"]
        labelled = storage.read_key(FRAMES, key, columns).to_pylist() if scores.pixels else []
        by_frame = pixel_counts_by_frame(labelled, rois, scores.pixels, grid)
    except CodecError as exc:
        out.errors.append(f"{part['recording']}: {exc}")
        return out
    out.positives_without_roi = by_frame.pop(None, 0)
    rows = []
    for i, r in enumerate(rois):
        k = point_key(r)
        if spec.needs_depth and k not in scores.points:
            out.without_depth += 1  # a RoI without depth: nothing a point detector can score
            continue
        frame, world = frames.get(r["stamp_ns"]), worlds.get(r["stamp_ns"])
        fields = detect_roi(
            r,
            points.get(k),
            scores.points.get(k),
            scores.pixels.get(k),
            threshold,
            grid,
            cfg,
            world,
            by_frame.get(k),
        )
        rows.append(
            {
                "recording": r["recording"],
                "recording_sha256": key,
                "stamp_ns": r["stamp_ns"],
                "pepper_index": r["pepper_index"],
                "is_target": r["is_target"],
                "split": r["split"],
                "model_kind": model.kind,
                "model_version": version,
                "config": config_json,
                "detect_hash": dh,
                "threshold": raw_threshold,
                "grid": grid.tolist(),
                "score_seconds": scores.seconds.get(k, 0.0),
                "camera_frame_id": frame["frame_id"] if frame else None,
                "world_frame_id": world.world_frame if world else None,
                **fields,
            }
        )
        out.points += fields["n_points"]
        out.poses += fields["pose_position"] is not None
        out.score_seconds += scores.seconds.get(k, 0.0)
        out.filter_seconds += fields["filter_seconds"]
        if on_roi:
            on_roi(i + 1, len(rois))
    storage.replace(
        DETECTIONS,
        part_key(key, name),
        rows,
        cultivar=part["cultivar"],
        trip=part["trip"],
        model=name,
    )
    out.parts_built, out.rois = 1, len(rows)
    return out


def detect(
    storage: Storage,
    ref: str,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str | None = None,
    trip: str | None = None,
    on_roi: Callable[[int, int], None] | None = None,
) -> DetectSummary:
    """Score, filter and pose every RoI (of a cultivar / trip) with model `ref` (name[@version])."""
    plan = plan_detect(storage, ref, cfg, cultivar=cultivar, trip=trip)
    model = load_model(storage, plan.model)
    summary = DetectSummary(
        model=plan.model,
        parts_up_to_date=plan.up_to_date,
        recordings_without_depth=plan.without_depth,
        warnings=plan.warnings,
    )
    for part in plan.todo:
        s = detect_part(storage, cfg, plan, part, model, on_roi)
        for f in (
            "parts_built",
            "rois",
            "points",
            "poses",
            "score_seconds",
            "filter_seconds",
            "without_depth",
            "positives_without_roi",
        ):
            setattr(summary, f, getattr(summary, f) + getattr(s, f))
        summary.errors += s.errors
    if plan.damaged:
        _, summary.damaged_left = storage.read_readable(DETECTIONS, ["recording_sha256"])
        summary.damaged_rewritten = len(set(plan.damaged) - set(summary.damaged_left))
    return summary
