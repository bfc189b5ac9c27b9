"""The train step: fit one detector (any registered kind) from the ``rois`` / ``points`` datasets
into a versioned artefact.

The data selection is the same for every detector (`peduncle.training_data`); each detector's
module does its own fit. This step names the artefact (``<kind>-<cultivar>[-<N>f]``), versions it
by a content hash of what it was trained on and with, and saves the weights, ``config.json`` (the
whole pipeline config) and ``manifest.json`` (the datasets' parts and content hashes, the split,
the training frames, seed, validation figures, training time and package versions).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from . import artefacts, detectors
from .config import PipelineConfig
from .detectors.common import library_versions, now, package_version
from .storage import Storage
from .training_data import TrainProgress, TrainRequest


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
    """Train detector `kind` as `request` says; save it; return where and how well."""
    spec = detectors.get(kind)
    name = detectors.model_name(kind, request.cultivar, request.train_frames)
    start = time.perf_counter()
    fitted = spec.implementation().fit(storage, cfg, request, progress or TrainProgress())
    version = artefacts.content_version(
        {"kind": kind, **fitted.version_facts, "code": package_version()}
    )
    seconds = time.perf_counter() - start
    manifest = {
        "kind": kind,
        "cultivar": request.cultivar,
        "seed": request.seed,
        **fitted.manifest,
        "validation": fitted.validation,
        "training_seconds": seconds,
        "trained_at": now(),
        "versions": library_versions(),
    }
    path = artefacts.save(storage, name, version, fitted.save, manifest)
    return TrainResult(
        kind,
        name,
        version,
        path,
        fitted.validation,
        seconds,
        fitted.train_frames,
        fitted.train_items,
        fitted.items,
        fitted.details,
    )
