"""Example frames: target RoIs picked without randomness (a mix of cuts that succeed and fail)
and drawn with each model's kept points, its cutting pose and the old rule's; a colour-only RoI
(no depth: no points, no pose) with the pixels its model marked peduncle."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import cv2
import numpy as np
import pyarrow.compute as pc

from ..datasets import DETECTIONS, POINTS, ROIS
from ..detectors import ALL_CULTIVARS
from ..method import STEPS
from ..storage import Storage
from .data import ReportError, eq
from .plots import png_uri

ARROW_M = 0.03  # cutting-pose arrows are drawn this long along the axis
EXAMPLE_HEIGHT_PX = 240  # example crops are scaled to this height
# example drawing colours (BGR): chosen to stand out from green plants and red/yellow fruit
POINT_BGR = (255, 0, 255)
POSE_BGR = (255, 255, 0)
HEURISTIC_BGR = (0, 140, 255)
TRUTH_BGR = (255, 255, 255)


def _spread(items: list, k: int) -> list:
    """k items evenly spaced through a sorted list (deterministic, distinct when k <= len)."""
    n = len(items)
    return [items[(2 * i + 1) * n // (2 * k)] for i in range(k)] if k else []


def pick_examples(keys: list[tuple], success: dict[tuple, bool], n: int) -> list[tuple]:
    """A mix of cuts that succeed and fail (half each where there are enough)."""
    good = [k for k in keys if success.get(k)]
    bad = [k for k in keys if not success.get(k)]
    n_good = min(len(good), (n + 1) // 2)
    n_bad = min(len(bad), n - n_good)
    n_good = min(len(good), n - n_bad)
    return sorted(_spread(good, n_good) + _spread(bad, n_bad))


def _crop_shape(roi: dict) -> tuple[int, int]:
    """A RoI's crop size in pixels (rows, columns), from its box."""
    box = roi["roi_box"]
    return box["y1"] - box["y0"], box["x1"] - box["x0"]


def _when(stamp_ns: int) -> str:
    """A frame's stamp for people: UTC date and time to the millisecond."""
    t = datetime.fromtimestamp(stamp_ns // 1_000_000 / 1000.0, tz=UTC)
    return t.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _project(p: Any, k: dict, scale: float) -> tuple[int, int] | None:
    x, y, z = (float(v) for v in p)
    if z <= 1e-6:
        return None
    u = (k["fx"] * x / z + k["cx"]) * scale
    v = (k["fy"] * y / z + k["cy"]) * scale
    if not (abs(u) < 1e5 and abs(v) < 1e5):
        return None
    return round(u), round(v)


def _arrow(img: np.ndarray, pos: Any, axis: Any, k: dict, scale: float, bgr: tuple) -> bool:
    if pos is None or axis is None:
        return False
    a = _project(pos, k, scale)
    b = _project(np.asarray(pos) + ARROW_M * np.asarray(axis), k, scale)
    if a is None or b is None:
        return False
    cv2.arrowedLine(img, a, b, (0, 0, 0), 5, cv2.LINE_AA, tipLength=0.3)  # dark outline
    cv2.arrowedLine(img, a, b, bgr, 2, cv2.LINE_AA, tipLength=0.3)
    cv2.circle(img, a, 4, (0, 0, 0), -1, cv2.LINE_AA)
    cv2.circle(img, a, 3, bgr, -1, cv2.LINE_AA)
    return True


def marked_pixels(det: dict, shape: tuple[int, int]) -> np.ndarray | None:
    """A colour-only RoI's pixels its model marked peduncle (score at or above the row's raw
    operating threshold, the one its pixel counts are taken at), as a mask of the crop's
    `shape`; None for a RoI scored point-wise (or scores of another size)."""
    scores = det.get("pixel_scores")
    if scores is None or det.get("point_stage") is not None or len(scores) != shape[0] * shape[1]:
        return None
    return np.asarray(scores, np.float64).reshape(shape) >= det["threshold"]


def draw_example(roi: dict, points: dict | None, det: dict) -> str:
    """One model's view of one RoI, as a PNG data URI: the crop scaled up, the annotated
    peduncle's outline, the points the filter kept and both cutting poses as arrows; on a
    colour-only RoI, the pixels the model marked peduncle instead (`marked_pixels`)."""
    colour = cv2.imdecode(np.frombuffer(roi["colour_crop"], np.uint8), cv2.IMREAD_COLOR)
    if colour is None:
        raise ReportError(f"rois: colour crop of {roi['recording']} does not decode")
    h, w = colour.shape[:2]
    scale = EXAMPLE_HEIGHT_PX / max(h, 1)
    img = cv2.resize(colour, (max(1, round(w * scale)), EXAMPLE_HEIGHT_PX), cv2.INTER_LINEAR)
    marked = marked_pixels(det, (h, w))
    if marked is not None:  # half-tone magenta: the crop stays visible underneath
        big = cv2.resize(marked.astype(np.uint8), img.shape[1::-1], cv2.INTER_NEAREST) > 0
        img[big] = (img[big] // 2 + np.asarray(POINT_BGR, np.uint8) // 2).astype(np.uint8)
    box = roi["roi_box"]
    if roi["labels_crop"] is not None:  # the annotated peduncle, as a thin outline
        labels = cv2.imdecode(np.frombuffer(roi["labels_crop"], np.uint8), cv2.IMREAD_UNCHANGED)
        if labels is not None and labels.ndim == 2:
            mask = cv2.resize((labels == 1).astype(np.uint8), img.shape[1::-1], cv2.INTER_NEAREST)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(img, contours, -1, (0, 0, 0), 3, cv2.LINE_AA)  # visible on white
            cv2.drawContours(img, contours, -1, TRUTH_BGR, 1, cv2.LINE_AA)
    stage = det["point_stage"]
    if points is not None and stage is not None:
        final = np.flatnonzero(np.asarray(stage, np.uint8) >= len(STEPS))
        cols = np.asarray(points["pixel_col"], np.float64)[final] - box["x0"]
        rows = np.asarray(points["pixel_row"], np.float64)[final] - box["y0"]
        radius = max(1, round(scale / 2))
        for c, r in zip(cols, rows, strict=True):
            cv2.circle(
                img, (round((c + 0.5) * scale), round((r + 0.5) * scale)), radius, POINT_BGR, -1
            )
    k = None
    if None not in (roi["fx"], roi["fy"], roi["cx"], roi["cy"]):
        # the crop's intrinsics: the principal point moves with the crop's origin
        k = {
            "fx": roi["fx"],
            "fy": roi["fy"],
            "cx": roi["cx"] - box["x0"] + 0.5,
            "cy": roi["cy"] - box["y0"] + 0.5,
        }
    if k is not None:
        _arrow(img, det["heuristic_position"], det["heuristic_axis"], k, scale, HEURISTIC_BGR)
        _arrow(img, det["pose_position"], det["pose_axis"], k, scale, POSE_BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise ReportError("example frame: PNG encoding failed")
    return png_uri(buf.tobytes())


def example_frames(
    storage: Storage,
    trip: str,
    split: str,
    cultivar: str,
    models: list[dict],
    best: dict,
    errors: list[dict],
    n: int,
) -> list[dict]:
    """Up to `n` of the cultivar's target RoIs, chosen by `best`'s cut successes, each drawn
    once per model that detected it (`draw_example`)."""
    if n <= 0:
        return []
    flt = eq("trip", trip) & eq("split", split) & eq("is_target", True)
    if cultivar != ALL_CULTIVARS:
        flt = flt & eq("cultivar", cultivar)
    key_cols = ["recording", "stamp_ns", "pepper_index"]
    cands = storage.read(DETECTIONS, columns=key_cols, filter=flt & eq("model", best["model"]))
    keys = sorted({tuple(r.values()) for r in cands.to_pylist()})
    err = {
        (e["model"], e["recording"], e["stamp_ns"], e["pepper_index"]): e
        for e in errors
        if cultivar in (ALL_CULTIVARS, e["cultivar"])
    }
    success = {
        k: err[(best["model"], *k)]["cut_success"] for k in keys if (best["model"], *k) in err
    }
    chosen = pick_examples(keys, success, n)
    if not chosen:
        return []
    recs = sorted({k[0] for k in chosen})
    near = eq("trip", trip) & pc.field("recording").isin(recs)
    det_cols = [
        "model",
        *key_cols,
        "cultivar",
        "point_stage",
        "cluster_size",
        "pose_position",
        "pose_axis",
        "heuristic_position",
        "heuristic_axis",
        "threshold",
        "pixel_scores",
    ]
    dets = storage.read(DETECTIONS, columns=det_cols, filter=near & eq("is_target", True))
    det = {
        (d["model"], d["recording"], d["stamp_ns"], d["pepper_index"]): d for d in dets.to_pylist()
    }
    roi_cols = [*key_cols, "roi_box", "fx", "fy", "cx", "cy", "colour_crop", "labels_crop"]
    rois = {
        (r["recording"], r["stamp_ns"], r["pepper_index"]): r
        for r in storage.read(ROIS, columns=roi_cols, filter=near).to_pylist()
    }
    pts: dict[tuple, dict] = {}
    if storage.keys(POINTS):
        table = storage.read(POINTS, columns=[*key_cols, "pixel_row", "pixel_col"], filter=near)
        pts = {(r["recording"], r["stamp_ns"], r["pepper_index"]): r for r in table.to_pylist()}
    out = []
    for i, k in enumerate(chosen):
        roi = rois.get(k)
        if roi is None:
            continue
        panels = []
        for m in models:
            d = det.get((m["model"], *k))
            if d is None:
                continue
            e = err.get((m["model"], *k))
            marked = marked_pixels(d, _crop_shape(roi))
            panels.append(
                {
                    "model": m["model"],
                    "image": draw_example(roi, pts.get(k), d),
                    "cluster": d["cluster_size"],
                    # colour-only RoI: pixels marked peduncle (None: scored point-wise)
                    "pixels": None if marked is None else int(marked.sum()),
                    "has_pose": d["pose_position"] is not None,
                    "success": None if e is None else e["cut_success"],
                    "heuristic_success": None if e is None else e["heuristic_cut_success"],
                    "cut_error": None if e is None else e["cut_point_error_mm"],
                    "axis_error": None if e is None else e["axis_error_deg"],
                }
            )
        first = det.get((best["model"], *k), {})
        out.append(
            {
                "index": i + 1,
                "cultivar": first.get("cultivar", cultivar),
                "recording": k[0],
                "when": _when(k[1]),
                "pepper_index": k[2],
                "best_success": success.get(k),
                "panels": panels,
            }
        )
    return out
