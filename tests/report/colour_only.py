"""Colour-only RoIs written by hand into a report storage (`factory`'s): RoIs without depth (no
``depth_crop``, no points row) and their pixel-wise detections, as detection writes them, with
metrics rows made by evaluation's own `metrics_row` from those detections; a colour-only trip
(every RoI without depth) and a mixed one (the factory's RoIs with depth beside colour-only
ones)."""

from __future__ import annotations

import numpy as np

from peduncle.evaluation import metrics_row
from peduncle.metrics import counts

from .factory import MODELS, _key, _row, png, write_trip

COLOUR_TRIP, MIXED_TRIP = "2026-04-01", "2026-04-08"  # after the factory's trips
CULTIVAR = "greenhouse"  # the colour-only trip's
PIXEL_MODELS = {"miniinception-all-74f": "miniinception", "colour-only-all": "colour-only"}
GRID = [0.0, 0.5, 1.0]  # the colour-only trip's; the mixed one's is the factory's, [0, 1]
H, W = 30, 24  # a RoI's crop
FRAMES = 3  # colour-only frames per cultivar and trip, a target RoI and another RoI each


def _labels() -> np.ndarray:
    labels = np.full((H, W), 2, np.uint8)
    labels[2:12, 10:14] = 1  # 40 peduncle pixels
    return labels


def _scores(frame: int, model_index: int) -> np.ndarray:
    """A pixel detector's scores: most of the peduncle, and a patch of false positives that
    grows from frame to frame (intervals with a width)."""
    s = np.full((H, W), 0.1, np.float32)
    s[2:12, 10:13] = 0.9
    s[20:22, 0 : 4 + 6 * frame + 3 * model_index] = 0.8
    return s


def colour_rows(
    trip: str, cultivar: str, grid: list[float], site: str = "north"
) -> tuple[list[dict], dict]:
    """A cultivar's colour-only RoIs of a trip and, per model, their detections (their counts
    over `grid`: one trip's detections share one)."""
    labels = _labels()
    rois, dets = [], {m: [] for m in PIXEL_MODELS}
    for f in range(FRAMES):
        key = {"recording": f"{cultivar}-images", "stamp_ns": 1_775_000_000_000_000_000 + f}
        for index in (0, 1):
            x0 = 100 + 40 * index
            rois.append(
                _row(
                    "rois",
                    **key,
                    pepper_index=index,
                    site=site,
                    is_target=index == 0,
                    pepper_source="polygons",
                    pepper_box={"x0": x0, "y0": 230, "x1": x0 + W, "y1": 230 + H},
                    roi_box={"x0": x0, "y0": 215, "x1": x0 + W, "y1": 215 + H},
                    width=640,
                    height=480,
                    colour_crop=png(np.full((H, W, 3), (40, 140, 50), np.uint8)),
                    labels_crop=png(labels),
                    pepper_crop=png(np.zeros((H, W), np.uint8)),
                    up=[0.0, -1.0, 0.0],
                    split="test",
                )
            )
            for i, (model, kind) in enumerate(PIXEL_MODELS.items()):
                scores = _scores(f, i)
                raw = [counts(scores >= t, labels) for t in grid]
                dets[model].append(
                    _row(
                        "detections",
                        **key,
                        pepper_index=index,
                        is_target=index == 0,
                        split="test",
                        model_kind=kind,
                        model_version=f"v{_key(model)[:12]}",
                        config='{"filter": {"threshold": 0.5}}',
                        detect_hash=_key("detect", model)[:16],
                        threshold=0.5,
                        n_points=0,  # no depth: no points, no filter, no pose
                        pixel_scores=scores.ravel().tolist(),
                        survivors={
                            "threshold": int((scores >= 0.5).sum()),
                            "depth": 0,
                            "not_pepper": 0,
                            "in_box": 0,
                            "cluster": 0,
                        },
                        grid=grid,
                        raw_tp=[c.tp for c in raw],
                        raw_fp=[c.fp for c in raw],
                        raw_fn=[c.fn for c in raw],
                        score_seconds=0.01,
                    )
                )
    return rois, dets


def _facts(model: str) -> dict:
    if model in MODELS:
        _, frames, f1, _ = MODELS[model]
        return {"train_frames": frames, "validation_filtered_f1": f1, "validation_f1": f1 / 2}
    return {"train_frames": 3, "validation_f1": 0.2}  # a pixel detector's validation F1


def _write_metrics(storage, trip: str, models: list[str]) -> None:
    """Each model's metrics rows (all cultivars, and each), as evaluation makes them from the
    trip's detections and pose errors."""
    dets = [d for d in storage.read("detections").to_pylist() if d["trip"] == trip]
    errors = []
    if storage.keys("pose_errors"):
        errors = [e for e in storage.read("pose_errors").to_pylist() if e["trip"] == trip]
    for model in models:
        mine = [d for d in dets if d["model"] == model]
        theirs = [e for e in errors if e["model"] == model]
        rows = [metrics_row(mine, theirs, "all", "test", _facts(model))]
        for c in sorted({d["cultivar"] for d in mine}):
            rows.append(
                metrics_row(
                    [d for d in mine if d["cultivar"] == c],
                    [e for e in theirs if e["cultivar"] == c],
                    c,
                    "test",
                    _facts(model),
                )
            )
        storage.replace("metrics", _key("m", trip, model), rows, trip=trip, model=model)


def _write_colour(storage, trip: str, cultivar: str, grid: list[float]) -> None:
    rois, dets = colour_rows(trip, cultivar, grid)
    where = {"cultivar": cultivar, "trip": trip}
    storage.replace("rois", _key("r-colour", trip, cultivar), rois, **where)
    for model, rows in dets.items():
        key = _key("d-colour", trip, cultivar, model)
        storage.replace("detections", key, rows, **where, model=model)


def write_colour_only_trip(storage) -> None:
    """A trip of colour images only: every RoI without depth, two pixel detectors."""
    _write_colour(storage, COLOUR_TRIP, CULTIVAR, GRID)
    _write_metrics(storage, COLOUR_TRIP, list(PIXEL_MODELS))


def write_mixed_trip(storage) -> None:
    """The factory's trip with depth (both cultivars, every model), and colour-only RoIs of
    ducati beside them (scored by the pixel detectors only)."""
    write_trip(storage, MIXED_TRIP)
    _write_colour(storage, MIXED_TRIP, "ducati", [0.0, 1.0])
    _write_metrics(storage, MIXED_TRIP, sorted({*MODELS, *PIXEL_MODELS}))
