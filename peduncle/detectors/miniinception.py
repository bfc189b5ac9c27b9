"""MiniInception as a detector: trained on the annotated RoI crops (pixel labels), scoring every
pixel of a RoI's colour crop in one dense pass; the points take the scores of their pixels.

The network and its training engine are `peduncle.models.miniinception` and
`peduncle.models.engine`; this module connects them to the datasets and the artefact store.
"""

from __future__ import annotations

import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from ..config import MiniInceptionConfig, PipelineConfig
from ..datasets import ROIS
from ..models import engine
from ..models.miniinception import GEOMETRY, MiniInception, fold_batchnorm, parameter_count
from ..splits import TRAIN, VALIDATION
from ..storage import Storage
from ..training_data import (
    Fitted,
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
)

KIND = "miniinception"
WEIGHTS_FILE = "weights.pt"


@dataclass
class MiniInceptionDetector(PixelDetector):
    kind: ClassVar[str] = KIND
    model: MiniInception
    cfg: MiniInceptionConfig
    manifest: dict[str, Any]
    path: str

    @property
    def bf16(self) -> bool:
        """Whether scoring runs in bf16 (`engine.score_in_bf16`, with the training's check)."""
        return engine.score_in_bf16(self.cfg, self.manifest.get("scoring", {}).get("bf16"))

    def score_crops(self, crops: list[np.ndarray]) -> list[np.ndarray]:
        """P(peduncle) per pixel of RGB crops (dense mode)."""
        with engine.torch_threads(self.cfg.threads, deterministic=False):
            return engine.score_crops(self.model, crops, self.cfg, bf16=self.bf16)


def load_samples(
    storage: Storage, rows: list[dict], cfg: MiniInceptionConfig, keep_crop: bool
) -> list[engine.Sample]:
    """The training samples (working-size image and targets) of the RoIs `rows`."""
    return [
        engine.make_sample(rgb, labels, cfg, keep_crop, key)
        for key, rgb, labels in labelled_crops(storage, rows)
    ]


def fit(
    storage: Storage, cfg: PipelineConfig, request: TrainRequest, progress: TrainProgress
) -> Fitted:
    """Train on the annotated RoI crops of the chosen training frames; keep the epoch with the
    best validation F1."""
    mcfg = cfg.miniinception
    epochs = request.epochs or mcfg.epochs
    progress.stage("selecting frames")
    rows = annotated_rois(storage, request.cultivar, mcfg.include_non_target)
    chosen, available = training_frames(rows, request.train_frames, request.seed, request.cultivar)
    train_rows = [r for r in rows if r["split"] == TRAIN and frame_key(r) in chosen]
    val_rows = [r for r in rows if r["split"] == VALIDATION]
    progress.stage("reading RoI crops")
    train = load_samples(storage, train_rows, mcfg, keep_crop=False)
    val = load_samples(storage, val_rows, mcfg, keep_crop=True)
    progress.start(epochs * -(-len(train) // mcfg.batch_size))
    with tempfile.TemporaryDirectory(prefix="peduncle-ckpt-") as ckpt:
        fitted = engine.fit(
            train,
            val,
            mcfg,
            request.seed,
            epochs,
            Path(ckpt),
            on_step=progress.step,
            on_epoch=progress.epoch,
        )
    data = {"rois": dataset_facts(ROIS, train_rows + val_rows)}
    frames = frames_facts(chosen, request.train_frames, available)
    manifest = {
        "datasets": data,
        "split": {
            "train": split_facts(train_rows, "rois", len(train)),
            "validation": split_facts(val_rows, "rois", len(val)),
        },
        "train_frames": frames,
        "architecture": {
            "parameters": parameter_count(fitted.model),
            "receptive_field": GEOMETRY.receptive_field,
            "output_stride": GEOMETRY.stride,
            "working_size": mcfg.working_size,
            "resize": mcfg.resize,
        },
        "training": {
            "epochs": epochs,
            "best_epoch": fitted.best_epoch,
            "precision": fitted.precision,
            "class_weights": fitted.class_weights,
            "history": [asdict(h) for h in fitted.history],
            "step_losses": fitted.step_losses,
        },
    }

    if val and mcfg.score_bf16 is not False and (mcfg.score_bf16 or engine.native_bf16()):
        progress.stage("checking bf16 scoring against fp32")
        folded = fold_batchnorm(fitted.model.eval())
        with engine.torch_threads(mcfg.threads, deterministic=False):
            manifest["scoring"] = {"bf16": engine.bf16_check(folded, [s.crop for s in val], mcfg)}

    def save(directory: Path) -> None:
        torch.save(fitted.model.state_dict(), directory / WEIGHTS_FILE)
        save_config(directory, cfg)

    return Fitted(
        save=save,
        version_facts={
            "data": data["rois"]["content_sha256"],
            "frames": frames["frames_sha256"],
            "config": asdict(mcfg),
            "epochs": epochs,
            "seed": request.seed,
        },
        manifest=manifest,
        validation=fitted.validation,
        train_frames=len(chosen),
        train_items=len(train),
        items="RoIs",
        detector=MiniInceptionDetector(fold_batchnorm(fitted.model.eval()), mcfg, {}, ""),
        details={"best_epoch": fitted.best_epoch, "parameters": parameter_count(fitted.model)},
    )


def load(folder: Path, manifest: dict[str, Any], path: str) -> MiniInceptionDetector:
    cfg = load_config(folder)
    model = MiniInception()
    try:
        state = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise ModelLoadError(
            f"model artefact {path}: {WEIGHTS_FILE} does not load as MiniInception "
            f"weights (missing, damaged, or from an incompatible version): "
            f"{type(exc).__name__}: {str(exc)[:300]}"
        ) from exc
    # folded once here, not per scoring call (a copy of the weights each time)
    model = fold_batchnorm(model.to(memory_format=torch.channels_last).eval())
    return MiniInceptionDetector(model, cfg.miniinception, manifest, path)
