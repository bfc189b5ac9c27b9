"""The colour-only baseline: the HSV naive Bayes colour model (the pepper detector's classifier,
`peduncle.pepper.PepperModel`) trained on the peduncle labels instead of the fruit's.

It answers "how much of a detector's figure does colour alone explain?": the peduncle is green
like the stem, leaves and unripe fruit, so a per-pixel colour rule is the floor a detector must
clear. Trained on the same annotated RoI crops as MiniInception (positive = peduncle pixels,
negative = the labelled negative region; unlabelled pixels ignored), it scores every pixel of a
crop with the posterior P(peduncle | HSV) = sigmoid(log-odds), and the points take their pixels'
scores, so it runs through the same filter, evaluation and report as the study's detectors.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..config import PipelineConfig
from ..datasets import ROIS
from ..metrics import NEGATIVE, POSITIVE, pr_summary
from ..pepper import PepperModel, rgb_to_hsv
from ..splits import TRAIN, VALIDATION
from ..storage import Storage
from ..training_data import (
    Fitted,
    TrainError,
    TrainProgress,
    TrainRequest,
    annotated_rois,
    dataset_facts,
    frame_key,
    frames_facts,
    labelled_crops,
    split_facts,
    training_frames,
)
from .common import (
    ModelLoadError,
    PixelDetector,
    load_config,
    save_config,
    sigmoid,
)

KIND = "colour-only"


@dataclass
class ColourDetector(PixelDetector):
    kind: ClassVar[str] = KIND
    model: PepperModel  # "pepper" is here "peduncle": the same classifier on other labels
    manifest: dict[str, Any]
    path: str

    def score_crops(self, crops: list[np.ndarray]) -> list[np.ndarray]:
        return [sigmoid(self.model.log_odds_hsv(rgb_to_hsv(c))) for c in crops]


def labelled_pixels(storage: Storage, rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """HSV (n, 3) and labels (n,) of the labelled (positive or negative) pixels of RoIs `rows`."""
    hsv, labels = [np.zeros((0, 3), np.uint8)], [np.zeros(0, np.uint8)]
    for _key, rgb, lab in labelled_crops(storage, rows):
        keep = (lab == POSITIVE) | (lab == NEGATIVE)
        hsv.append(rgb_to_hsv(rgb)[keep])
        labels.append(lab[keep])
    return np.concatenate(hsv), np.concatenate(labels)


def fit(
    storage: Storage, cfg: PipelineConfig, request: TrainRequest, progress: TrainProgress
) -> Fitted:
    """Fit the colour model on the chosen frames' labelled RoI pixels; validate per pixel."""
    ccfg = cfg.colour
    progress.stage("selecting frames")
    rows = annotated_rois(storage, request.cultivar, include_non_target=True)
    chosen, available = training_frames(
        rows, request.train_frames, request.seed, request.cultivar, storage
    )
    train_rows = [r for r in rows if r["split"] == TRAIN and frame_key(r) in chosen]
    val_rows = [r for r in rows if r["split"] == VALIDATION]
    progress.stage("reading labelled pixels")
    hsv, labels = labelled_pixels(storage, train_rows)
    if len(labels) > ccfg.train_pixels:  # a seeded sample keeps memory and time bounded
        pick = np.random.default_rng(request.seed).choice(len(labels), ccfg.train_pixels, False)
        hsv, labels = hsv[np.sort(pick)], labels[np.sort(pick)]
    positive = labels == POSITIVE
    if not positive.any() or positive.all():
        raise TrainError("colour-only: the training RoIs need both peduncle and negative pixels")
    progress.stage(f"fitting ({int(positive.sum())} peduncle / {int((~positive).sum())} other px)")
    t0 = time.perf_counter()
    bins = {f: getattr(ccfg, f) for f in ("hue_bins", "saturation_bins", "value_bins", "smoothing")}
    model = PepperModel.fit(hsv, positive, replace(cfg.pepper, **bins), threshold=0.0)
    fit_s = time.perf_counter() - t0
    progress.stage("scoring validation pixels")
    vhsv, vlabels = labelled_pixels(storage, val_rows)
    t0 = time.perf_counter()
    scores = sigmoid(model.log_odds_hsv(vhsv))
    score_s = time.perf_counter() - t0
    validation = pr_summary(scores, vlabels) if len(vlabels) else {}
    if validation:
        validation["pixels_per_s"] = float(len(vlabels) / max(score_s, 1e-9))
    data = {"rois": dataset_facts(ROIS, train_rows + val_rows)}
    frames = frames_facts(chosen, request.train_frames, available)
    manifest = {
        "datasets": data,
        "split": {
            "train": {**split_facts(train_rows, "rois", len(train_rows)), "pixels": len(labels)},
            "validation": {**split_facts(val_rows, "rois", len(val_rows)), "pixels": len(vlabels)},
        },
        "train_frames": frames,
        "colour": {
            "config": asdict(ccfg),
            "prior_log_odds": model.log_prior_ratio,
            "fit_seconds": fit_s,
        },
    }

    def save(directory: Path) -> None:
        model.save(directory)
        save_config(directory, cfg)

    return Fitted(
        save=save,
        version_facts={
            "data": data["rois"]["content_sha256"],
            "frames": frames["frames_sha256"],
            "config": asdict(ccfg),
            "seed": request.seed,
        },
        manifest=manifest,
        validation=validation,
        train_frames=len(chosen),
        train_items=len(labels),
        items="pixels",
        detector=ColourDetector(model, {}, ""),
    )


def load(folder: Path, manifest: dict[str, Any], path: str) -> ColourDetector:
    load_config(folder)  # checks the artefact is whole (the model itself needs no config)
    try:
        model = PepperModel.load(folder)
    except ValueError as exc:
        raise ModelLoadError(f"model artefact {path}: {exc}") from exc
    return ColourDetector(model, manifest, path)
