"""A tiny synthetic storage for the report tests: rows written straight into the datasets the
report reads (metrics, pose_errors, detections, rois, points): three trips (two with detections,
one with metrics only), three models (two of them training-set size variants), two cultivars,
two sites."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pyarrow as pa

from peduncle.config import PipelineConfig
from peduncle.schema import load_schema
from peduncle.storage import Storage

TRIP, PREVIOUS, LATER = "2026-03-02", "2026-02-01", "2026-03-09"
UNLABELLED = "2026-03-16"  # detections, no annotations yet (`trips_storage` only)
MODELS = {  # name: (kind, train frames, filtered F1, cut success)
    "miniinception-all-41f": ("miniinception", 41, 0.62, 0.5),
    "miniinception-all-74f": ("miniinception", 74, 0.71, 0.75),
    "pfh-svm-all": ("pfh-svm", 24, 0.40, 0.25),
}
CULTIVARS = ("ducati", "mercuno")
TARGETS = 4  # target RoIs per cultivar
SITES = ("north", "south")  # recording r0 (the first target) at the first, r1 at the second
HOSTILE = "<script>alert(1)</script>"  # recording names are free text: must come out escaped
CFG = PipelineConfig.load(None, ["evaluation.examples=2"])


def _key(*parts: object) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:32]


def _zero(t: pa.DataType):
    if pa.types.is_string(t):
        return "x"
    if pa.types.is_binary(t):
        return b""
    if pa.types.is_boolean(t):
        return False
    if pa.types.is_integer(t):
        return 0
    if pa.types.is_floating(t):
        return 0.0
    if pa.types.is_list(t):
        return []
    return {f.name: _zero(f.type) for f in t}  # struct


def _row(dataset: str, **values) -> dict:
    """A schema-valid row: nulls where allowed, zeros elsewhere, then `values`."""
    row = {n: (None if null else _zero(t)) for n, t, null in load_schema(dataset).columns}
    unknown = set(values) - set(row)
    assert not unknown, unknown
    return {**row, **values}


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def _curve(best: float, n: int = 5) -> dict:
    recall = np.linspace(1.0, 0.0, n)
    precision = np.linspace(0.2, 1.0, n)
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-9)
    f1 = f1 * best / f1.max()
    return {"precision": precision.tolist(), "recall": recall.tolist(), "f1": f1.tolist()}


def metrics_row(model: str, cultivar: str, scale: float = 1.0) -> dict:
    kind, frames, f1, cut = MODELS[model]
    f1, cut = f1 * scale, cut * scale
    row = _row(
        "metrics",
        cultivar=cultivar,
        split="test",
        model_kind=kind,
        model_version=f"v{_key(model)[:12]}",
        train_frames=frames,
        frames=TARGETS,
        fruit_seen=TARGETS + 2,
        targets=TARGETS,
        peduncles_found=TARGETS - 1,
        point_rois=TARGETS + 2,
        operating_threshold=0.5,
        grid=np.linspace(0, 1, 5).tolist(),
        raw_best_f1=f1 / 2,
        filtered_best_f1=f1,
        raw_f1_at_operating=f1 / 2 - 0.05,  # a validation threshold does a little worse
        filtered_f1_at_operating=f1 - 0.05,
        raw_ap=f1 / 2,
        filtered_ap=f1,
        truth_targets=TARGETS,
        points_per_s=12345.0,
        detect_hashes=[_key("detect", model)[:16]],
        pose_cut_success_rate=cut,
        heuristic_cut_success_rate=0.25,
        validation_filtered_f1=f1,  # the validation split ranks the models as the test does here
        pepper_tp=2 * TARGETS,
        pepper_fp=2,
        pepper_fn=1,
        pepper_precision=2 * TARGETS / (2 * TARGETS + 2),
        pepper_recall=2 * TARGETS / (2 * TARGETS + 1),
    )
    for stage, best in (("raw", f1 / 2), ("filtered", f1)):
        row.update({f"{stage}_{k}": v for k, v in _curve(best).items()})
    for who, base in (("pose", 5.0), ("heuristic", 20.0)):
        for q in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg"):
            row[f"{who}_{q}_median"], row[f"{who}_{q}_p90"] = base, 2 * base
    return row


def write_metrics(storage: Storage, trip: str, models: list[str], scale: float) -> None:
    for model in models:
        rows = [metrics_row(model, c, scale) for c in ("all", *CULTIVARS)]
        storage.replace("metrics", _key("m", trip, model), rows, trip=trip, model=model)


def write_trip(storage: Storage, trip: str, labelled: bool = True) -> None:
    """A trip's RoIs, points, detections and pose errors (`labelled` False: no annotations, the
    detections-only report's case)."""
    h, w, x0, y0 = 30, 24, 300, 200
    fx = fy = 615.0
    cx, cy = 320.0, 240.0
    for ci, cultivar in enumerate(CULTIVARS):
        rois, points, dets = [], [], {m: [] for m in MODELS}
        for t in range(TARGETS):
            site = min(t, 1)  # north: one target, found; south: three, one found
            recording = f"{cultivar}{HOSTILE if ci == 0 else ''}_r{site}"
            stamp = 1_772_440_000_000_000_000 + t * 100_000_000
            rng = np.random.default_rng(t)
            colour = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
            labels = np.full((h, w), 2, np.uint8)
            labels[2:12, 10:14] = 1
            key = {"recording": recording, "stamp_ns": stamp}
            rois.append(
                _row(
                    "rois",
                    **key,
                    site=SITES[site],
                    is_target=True,
                    roi_box={"x0": x0, "y0": y0, "x1": x0 + w, "y1": y0 + h},
                    width=640,
                    height=480,
                    fx=fx,
                    fy=fy,
                    cx=cx,
                    cy=cy,
                    colour_crop=png(colour),
                    labels_crop=png(labels) if labelled else None,
                    pepper_crop=png(np.zeros((h, w), np.uint8)),
                    up=[0.0, -1.0, 0.0],
                    split="test",
                )
            )
            rr, cc = np.mgrid[2:12, 10:14]
            n = rr.size
            points.append(
                _row(
                    "points",
                    **key,
                    n_points=n,
                    xyz=[0.0] * (3 * n),
                    pixel_row=(rr.ravel() + y0).tolist(),
                    pixel_col=(cc.ravel() + x0).tolist(),
                    rgb=[0] * (3 * n),
                    hsv=[0] * (3 * n),
                    is_pepper=[False] * n,
                    split="test",
                )
            )
            # a pose 0.3 m ahead, inside the crop; every other target gets none
            z = 0.3
            pos = [(x0 + 12 - cx) * z / fx, (y0 + 8 - cy) * z / fy, z]
            for model, (kind, *_rest) in MODELS.items():
                found = t % 2 == 0
                dets[model].append(
                    _row(
                        "detections",
                        **key,
                        is_target=True,
                        split="test",
                        model_kind=kind,
                        model_version=f"v{_key(model)[:12]}",
                        config='{"filter": {"threshold": 0.5}}',
                        detect_hash=_key("detect", model)[:16],
                        threshold=0.5,
                        n_points=n,
                        point_stage=[5 if found else 3] * n,
                        survivors={
                            "threshold": n,
                            "depth": n,
                            "not_pepper": n,
                            "in_box": n if found else 0,
                            "cluster": n if found else 0,
                        },
                        cluster_size=n if found else 0,
                        pose_position=pos if found else None,
                        pose_axis=[0.0, -1.0, 0.0] if found else None,
                        heuristic_position=[pos[0] + 0.005, pos[1] + 0.01, z],
                        heuristic_axis=[0.0, -1.0, 0.0],
                        grid=[0.0, 1.0],
                        # counts that differ from frame to frame: intervals with a width
                        raw_tp=[n - t, 0],
                        raw_fp=[t + 1, 0],
                        raw_fn=[t, n],
                        filtered_tp=[n - t if found else 0, 0],
                        filtered_fp=[1, 0],
                        filtered_fn=[t if found else n, n],
                        score_seconds=0.01,
                    )
                )
        where = {"cultivar": cultivar, "trip": trip}
        storage.replace("rois", _key("r", trip, cultivar), rois, **where)
        storage.replace("points", _key("p", trip, cultivar), points, **where)
        for model, rows in dets.items():
            storage.replace(
                "detections", _key("d", trip, cultivar, model), rows, **where, model=model
            )
    if not labelled:
        return  # no truth to measure poses against either
    for model in MODELS:
        errors = [
            {
                "cultivar": d["cultivar"],
                "recording": d["recording"],
                "stamp_ns": d["stamp_ns"],
                "pepper_index": 0,
                "split": "test",
                "has_pose": d["pose_position"] is not None,
                "centreline_error_mm": 3.0 if d["pose_position"] else None,
                "cut_point_error_mm": 6.0 if d["pose_position"] else None,
                "axis_error_deg": 4.0 if d["pose_position"] else None,
                "cut_success": d["pose_position"] is not None,
                "heuristic_centreline_error_mm": 20.0,
                "heuristic_cut_point_error_mm": 30.0,
                "heuristic_axis_error_deg": 10.0,
                "heuristic_cut_success": False,
            }
            for d in storage.read("detections").to_pylist()
            if d["model"] == model and d["trip"] == trip
        ]
        storage.replace("pose_errors", _key("e", trip, model), errors, trip=trip, model=model)


def write_frames(storage: Storage, trip: str, date: str | None, key: str | None = None) -> None:
    """One frames row naming the trip's date, or none (the report reads little else from
    frames: a trip with a report but no frames any more is not in the index); `key`: its
    part's (another trip's: the recording moved here)."""
    row = _row("frames", recording="r0", stamp_ns=0, date=date, site=SITES[0])
    storage.replace("frames", key or _key("f", trip), [row], cultivar=CULTIVARS[0], trip=trip)


def make_storage(root) -> Storage:
    """Two trips a week apart with every model's results (the later one a little better), and
    an earlier trip with results for one model only (no size variant, no detections)."""
    storage = Storage(root)
    for trip in (TRIP, LATER):
        write_trip(storage, trip)
    write_metrics(storage, TRIP, list(MODELS), 1.0)
    write_metrics(storage, LATER, list(MODELS), 1.1)
    write_metrics(storage, PREVIOUS, ["pfh-svm-all"], 0.8)
    rules = {"every RoI pixel is peduncle": {"f1": 0.08}, "a cue": {"f1": 0.2}}
    hardness = {"seed": 1, "results": dict.fromkeys(CULTIVARS, rules)}  # sim-hardness --out
    storage.write_bytes(storage.path("reports", "sim-hardness.json"), json.dumps(hardness).encode())
    return storage
