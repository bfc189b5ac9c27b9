"""The train step: fit one detector (any registered kind) from the ``rois`` / ``points`` datasets
into a versioned artefact.

The data selection is the same for every detector (`peduncle.training_data`); each detector's
module does its own fit. This step names the artefact (``<kind>-<cultivar>[-<N>f]``), versions it
by a content hash of what it was trained on and with, and saves the weights, ``config.json`` (the
whole pipeline config) and ``manifest.json`` (the datasets' parts and content hashes, the split,
the training frames, seed, validation figures, training time and package versions).

Both operating thresholds are chosen on the validation split and stored in the manifest: the
raw one by the detector's own fit (best F1 of its scores), the filtered one here, by running the
fitted detector and the 5-step filter over the validation RoIs (best F1 after the filter).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
import pyarrow.compute as pc

from . import artefacts, detectors, package_version
from .config import PipelineConfig
from .datasets import ROIS
from .detect import box3d, depthless_positives, point_arrays, read_points, threshold_grid
from .filtering import filter_curve
from .metrics import pr_curve
from .splits import VALIDATION
from .storage import Storage
from .training_data import (
    TrainProgress,
    TrainRequest,
    and_,
    cultivar_filter,
    held_out_copies,
    learnt_frames,
)


@dataclass
class TrainResult:
    kind: str
    name: str
    version: str
    path: str
    validation: dict
    seconds: float
    train_frames: int
    train_items: int  # RoIs, sampled points or pixels: see `items`
    items: str = "RoIs"
    details: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"


def train(
    kind: str,
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    request: TrainRequest = TrainRequest(),
    progress: TrainProgress | None = None,
) -> TrainResult:
    """Train detector `kind` as `request` says; save it; return where and how well.

    A fine-tune (`request.init_from`, with `freeze`, `lr_scale`, and `trip_weights`) is for
    detectors whose module says ``FINE_TUNABLE = True`` (MiniInception); ValueError for the
    others. Its artefact has the usual name (``<kind>-<cultivar>[-<N>f]``, so it becomes that
    name's latest) and a version of its own: the detector's version facts include the parent's
    version and the options."""
    spec = detectors.get(kind)
    name = detectors.model_name(kind, request.cultivar, request.train_frames)
    start = time.perf_counter()
    progress = progress or TrainProgress()
    implementation = spec.implementation()
    asked = request.fine_tuning_options()
    if asked and not getattr(implementation, "FINE_TUNABLE", False):
        raise ValueError(
            f"{kind} takes no {', '.join(asked)}: only {' and '.join(fine_tunable_kinds())} "
            "can be fine-tuned (init_from, freeze, lr_scale) or weighted by trip"
        )
    fitted = implementation.fit(storage, cfg, request, progress)
    progress.stage("choosing the filtered threshold on validation")
    validation = {**fitted.validation, **filtered_threshold(storage, fitted.detector, cfg, request)}
    version = artefacts.content_version(
        {"kind": kind, **fitted.version_facts, "code": package_version()}
    )
    seconds = time.perf_counter() - start
    own = {sha for facts in fitted.manifest.get("datasets", {}).values() for sha in facts["parts"]}
    manifest = {
        "kind": kind,
        "cultivar": request.cultivar,
        "seed": request.seed,
        **fitted.manifest,
        # the frames it learnt from, by their pixels: still known once their bytes are gone
        # (images saved again: `learnt_from`)
        **learnt_frames(storage, own),
        "validation": validation,
        "training_seconds": seconds,
        "trained_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _library_versions(),
    }
    path = artefacts.save(storage, name, version, fitted.save, manifest)
    return TrainResult(
        kind,
        name,
        version,
        path,
        validation,
        seconds,
        fitted.train_frames,
        fitted.train_items,
        fitted.items,
        fitted.details,
        [
            *stale_build(storage, cfg, own),
            *([w] if (w := held_out_copies(storage, manifest)) else []),
        ],
    )


def stale_build(storage: Storage, cfg: PipelineConfig, parts: set[str]) -> list[str]:
    """Why the RoIs a model just learnt from (of the recordings `parts`) are not its trips'
    frames and labels as they are now (`catalog.stale_build_notes`: labels corrected and
    re-ingested, frames replaced or moved, no build since): it learnt the old ones (once
    unsaid: sweep 23, E1)."""
    from .catalog import stale_build_notes  # the catalog imports the training modules

    rois = storage.read(ROIS, columns=["trip", "recording_sha256"]).to_pylist()
    trips = sorted({r["trip"] for r in rois if r["recording_sha256"] in parts})
    notes = stale_build_notes(storage, cfg, None, "this model learnt the labels")
    return [notes[t] for t in trips if t in notes]


def fine_tunable_kinds() -> list[str]:
    """The detector kinds that take `TrainRequest.init_from` (and its options)."""
    return [
        k
        for k in detectors.kinds()
        if getattr(detectors.get(k).implementation(), "FINE_TUNABLE", False)
    ]


def _library_versions() -> dict:
    import sklearn
    import torch

    return {
        "peduncle": package_version(),
        "torch": torch.__version__,
        "sklearn": sklearn.__version__,
    }


def filtered_threshold(
    storage: Storage, detector: detectors.Detector, cfg: PipelineConfig, request: TrainRequest
) -> dict:
    """The grid threshold of best F1 after the 5-step filter, summed over the annotated
    validation RoIs with points (what the robot runs: score, filter, cut), with that F1 and the
    filtered AP; nothing without such RoIs (or when none can be scored)."""
    where = and_(cultivar_filter(request.cultivar), pc.field("split") == VALIDATION)
    rois = storage.read(ROIS, filter=where & pc.field("labels_crop").is_valid()).to_pylist()
    grid = threshold_grid(cfg)
    total = np.zeros((len(grid), 3), np.int64)
    for sha in sorted({r["recording_sha256"] for r in rois}):
        mine = sorted(
            (r for r in rois if r["recording_sha256"] == sha),
            key=lambda r: (r["stamp_ns"], r["pepper_index"]),
        )
        points = read_points(storage, sha, detector.kind)
        try:
            scores = detector.score(mine, points)
        except detectors.ScoringError:  # e.g. points built without features: not this part
            continue
        for r in mine:
            key = (r["stamp_ns"], r["pepper_index"])
            p = points.get(key)
            if p is None or p["label"] is None or key not in scores.points:
                continue
            xyz, is_pepper, labels = point_arrays(p)
            curve = filter_curve(
                xyz, scores.points[key], is_pepper, box3d(r), labels, grid, cfg.filter
            )
            total += [[c.tp, c.fp, c.fn] for c in curve.filtered]
            total[:, 2] += depthless_positives(r, labels)  # as detection counts them
    if not (total[:, 0] + total[:, 2]).any():  # no labelled peduncle point
        return {}
    curve = pr_curve(grid, *total.T)
    return {
        "filtered_threshold": curve.best_threshold,
        "filtered_f1": curve.best_f1,
        "filtered_ap": curve.average_precision,
    }
