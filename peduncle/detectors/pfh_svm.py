"""PFH-SVM as a detector: an RBF SVM on each 3D point's 36 features (HSV + 33-bin FPFH), trained
on a class-balanced sample of the annotated training points; it scores points only, so it needs
depth. Its decision value goes through a sigmoid onto the 0..1 scale every detector shares.

The SVM itself (fit, exact fast decision function, arrays without pickle) is
`peduncle.models.svm`; this module connects it to the datasets and the artefact store.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..codecs import decode_png
from ..config import FeatureConfig, PipelineConfig
from ..datasets import FRAMES, POINTS, ROIS
from ..features import FPFH_BINS, point_features, roi_features
from ..geometry import Intrinsics
from ..metrics import pr_summary
from ..models.svm import SvmModel, fit_svm
from ..roi import Box
from ..splits import TRAIN, VALIDATION
from ..storage import Storage
from ..training_data import (
    POINT_COLUMNS,
    Fitted,
    TrainError,
    TrainProgress,
    TrainRequest,
    and_,
    annotated_rois,
    cultivar_filter,
    dataset_facts,
    frame_key,
    frames_facts,
    split_facts,
    training_frames,
)
from . import Scores, ScoringError
from .common import (
    ModelLoadError,
    StoredDetector,
    load_config,
    save_config,
    sigmoid,
    validation_threshold,
)

KIND = "pfh-svm"


@dataclass
class PfhSvmDetector(StoredDetector):
    kind: ClassVar[str] = KIND
    model: SvmModel
    features: FeatureConfig
    manifest: dict[str, Any]
    path: str
    score_batch: int = 8192
    threads: int = 2

    def decision(self, features: np.ndarray) -> np.ndarray:
        """Decision values of raw 36-dim features (HSV 0..1 + FPFH)."""
        return self.model.decision_function(features, self.score_batch, self.threads)

    @property
    def threshold(self) -> float | None:
        t = validation_threshold(self.manifest)  # a decision value: onto the 0..1 scale
        return None if t is None else float(sigmoid(np.array([t]))[0])

    def score(self, rois: list[dict], points: dict[tuple[int, int], dict]) -> Scores:
        out = Scores({}, {}, {})
        for r in rois:
            key = (r["stamp_ns"], r["pepper_index"])
            p = points.get(key)
            if p is None:  # colour-only RoI: PFH-SVM needs 3D points
                continue
            if p["fpfh"] is None:
                raise ScoringError(
                    f"{r['recording']} @ {r['stamp_ns']}: points were built without features "
                    "(--no-features); rebuild them to score with PFH-SVM"
                )
            hsv = np.asarray(p["hsv"], np.uint8).reshape(-1, 3)
            fpfh = np.asarray(p["fpfh"], np.float32).reshape(-1, FPFH_BINS)
            t0 = time.perf_counter()
            out.points[key] = sigmoid(self.decision(point_features(hsv, fpfh)))
            out.seconds[key] = time.perf_counter() - t0
        return out


def _flat(t: pa.Table, name: str, width: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """A list column as (values reshaped to (-1, width), row offsets in items)."""
    arr = t.column(name).combine_chunks()
    offsets = arr.offsets.to_numpy() // width
    values = arr.values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    return values.reshape(-1, width), offsets


def _missing_fpfh(
    storage: Storage, rows: list[dict], cfg: PipelineConfig
) -> dict[tuple, np.ndarray]:
    """FPFH of RoIs whose points were built without features, from their frames' depth."""
    out = {}
    if not rows:
        return out
    parts = sorted({r["recording_sha256"] for r in rows})
    rois = {
        (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]): r
        for r in storage.read(
            ROIS,
            columns=[
                "recording_sha256",
                "stamp_ns",
                "pepper_index",
                "roi_box",
                "fx",
                "fy",
                "cx",
                "cy",
            ],
            filter=pc.field("recording_sha256").isin(parts),
        ).to_pylist()
    }
    frames = {
        (f["recording_sha256"], f["stamp_ns"]): f["depth"]
        for f in storage.read(
            FRAMES,
            columns=["recording_sha256", "stamp_ns", "depth"],
            filter=pc.field("recording_sha256").isin(parts),
        ).to_pylist()
    }
    for r in rows:
        key = (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
        roi = rois[key]
        depth = decode_png(frames[key[:2]], np.uint16, f"depth {key}") / 1000.0
        k = Intrinsics(roi["fx"], roi["fy"], roi["cx"], roi["cy"])
        out[key] = roi_features(depth, Box(**roi["roi_box"]), k, cfg.features)[1]
    return out


def load_points(
    storage: Storage, expr, cfg: PipelineConfig
) -> tuple[np.ndarray, np.ndarray, list[dict], np.ndarray]:
    """36-dim features and labels of the annotated points matching `expr`, their rows, and
    each row's number of points."""
    t = storage.read(POINTS, columns=POINT_COLUMNS, filter=expr & pc.field("label").is_valid())
    rows = t.select([c for c in POINT_COLUMNS if c not in ("hsv", "label", "fpfh")]).to_pylist()
    if not rows:
        return (
            np.zeros((0, 3 + FPFH_BINS), np.float32),
            np.zeros(0, np.uint8),
            rows,
            np.zeros(0, int),
        )
    hsv, offs = _flat(t, "hsv", 3, np.uint8)
    labels, _ = _flat(t, "label", 1, np.uint8)
    labels = labels.ravel()
    fpfh_col = t.column("fpfh")
    if fpfh_col.null_count == 0:
        fpfh, _ = _flat(t, "fpfh", FPFH_BINS, np.float32)
    else:
        valid = fpfh_col.is_valid().to_numpy(zero_copy_only=False)
        missing = _missing_fpfh(
            storage, [r for r, v in zip(rows, valid, strict=True) if not v], cfg
        )
        chunks = []
        for r, v, a in zip(rows, valid, fpfh_col.to_pylist(), strict=True):
            key = (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
            chunks.append(np.asarray(a, np.float32).reshape(-1, FPFH_BINS) if v else missing[key])
        fpfh = np.concatenate(chunks)
    if len(fpfh) != len(hsv):
        raise TrainError("points dataset: fpfh and hsv lengths differ")
    return point_features(hsv, fpfh), labels, rows, np.diff(offs)


def fit(
    storage: Storage, cfg: PipelineConfig, request: TrainRequest, progress: TrainProgress
) -> Fitted:
    """Fit the SVM on a balanced sample of the chosen frames' annotated points; validate."""
    progress.stage("selecting frames")
    rows = annotated_rois(storage, request.cultivar, include_non_target=True)
    chosen, available = training_frames(
        rows, request.train_frames, request.seed, request.cultivar, storage
    )
    base = cultivar_filter(request.cultivar)
    progress.stage("reading training points")
    x, y, train_rows, lengths = load_points(storage, and_(base, pc.field("split") == TRAIN), cfg)
    keep_row = np.array([frame_key(r) in chosen for r in train_rows], bool)
    if not keep_row.all():  # keep the chosen frames' points only
        keep = np.repeat(keep_row, lengths)
        x, y = x[keep], y[keep]
        train_rows = [r for r, k in zip(train_rows, keep_row, strict=True) if k]
    if not train_rows:
        raise TrainError(
            "no annotated training points: PFH-SVM needs 3D points, from frames with depth "
            "(RGB-D recordings)"
            + (
                f"; the {len(chosen)} annotated training frame(s) have none (colour-only "
                "frames: train miniinception or colour-only on them)"
                if chosen
                else " and annotations"
            )
        )
    progress.stage(
        f"fitting the SVM ({int((y == 1).sum())} peduncle / {int((y == 2).sum())} other points)"
    )
    fitted = fit_svm(x, y, cfg.svm, request.seed)
    train_points = {"points": int(len(y)), "positives": int((y == 1).sum())}
    del x, y
    progress.stage("scoring validation points")
    xv, yv, val_rows, _ = load_points(storage, and_(base, pc.field("split") == VALIDATION), cfg)
    keepv = (yv == 1) | (yv == 2)
    t0 = time.perf_counter()
    scores = fitted.model.decision_function(xv[keepv], cfg.svm.score_batch, cfg.svm.threads)
    score_s = time.perf_counter() - t0
    validation = pr_summary(scores, yv[keepv]) if len(val_rows) else {}
    if validation:
        validation["points_per_s"] = float(keepv.sum() / max(score_s, 1e-9))
    data = {
        "points": dataset_facts(POINTS, train_rows + val_rows),
        "rois": dataset_facts(ROIS, rows),  # the annotated RoIs the frames were chosen from
    }
    frames = frames_facts(chosen, request.train_frames, available)
    manifest = {
        "datasets": data,
        "split": {
            "train": {**split_facts(train_rows, "rois", len(train_rows)), **train_points},
            "validation": {
                **split_facts(val_rows, "rois", len(val_rows)),
                "points": int(keepv.sum()),
            },
        },
        "train_frames": frames,
        "svm": {
            "best_params": fitted.best_params,
            "cv_average_precision": fitted.cv_score,
            "cv_results": fitted.cv_results,
            "sample_size": fitted.sample_size,
            "support_vectors": int(len(fitted.model.support_vectors)),
            "fit_seconds": fitted.seconds,
        },
    }

    def save(directory: Path) -> None:
        fitted.model.save(directory)
        save_config(directory, cfg)

    return Fitted(
        save=save,
        version_facts={
            "data": data["points"]["content_sha256"],
            "frames": frames["frames_sha256"],
            "config": asdict(cfg.svm),
            "features": asdict(cfg.features),
            "seed": request.seed,
        },
        manifest=manifest,
        validation=validation,
        train_frames=len(chosen),
        train_items=fitted.sample_size,
        items="sampled points",
        detector=PfhSvmDetector(
            fitted.model, cfg.features, {}, "", cfg.svm.score_batch, cfg.svm.threads
        ),
        details={
            "best_params": fitted.best_params,
            "support_vectors": int(len(fitted.model.support_vectors)),
        },
    )


def load(folder: Path, manifest: dict[str, Any], path: str) -> PfhSvmDetector:
    cfg = load_config(folder)
    try:
        svm = SvmModel.load(folder)
        n = len(svm.support_vectors)
        ok = (
            svm.support_vectors.ndim == 2
            and svm.dual_coef.reshape(-1).shape == (n,)
            and svm.mean.shape == svm.scale.shape == (svm.support_vectors.shape[1],)
            and np.isfinite(svm.gamma)
        )
        if not ok:
            raise ValueError(
                f"array shapes do not fit together: support_vectors "
                f"{svm.support_vectors.shape}, dual_coef {svm.dual_coef.shape}, mean "
                f"{svm.mean.shape}, scale {svm.scale.shape}"
            )
    except Exception as exc:  # noqa: BLE001 - numpy/zipfile raise many types for a bad file
        raise ModelLoadError(
            f"model artefact {path}: the SVM arrays do not load (missing, damaged, or from an "
            f"incompatible version): {type(exc).__name__}: {str(exc)[:300]}"
        ) from exc
    return PfhSvmDetector(svm, cfg.features, manifest, path, cfg.svm.score_batch, cfg.svm.threads)
