"""MiniInception as a detector: trained on the annotated RoI crops (pixel labels), scoring every
pixel of a RoI's colour crop in one dense pass; the points take the scores of their pixels.

The network and its training engine are `peduncle.models.miniinception` and
`peduncle.models.engine`; this module connects them to the datasets and the artefact store.

Fine-tuning (`TrainRequest.init_from`): training starts from a stored MiniInception's weights
(`load_parent`) instead of random ones, optionally with its first stages frozen and a lower
learning rate; the training RoIs of chosen trips can weigh more or less in the loss
(`TrainRequest.trip_weights`). The manifest's ``fine_tuning`` section records the parent (and
what it was trained on); the version hashes the parent's version and those options.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from .. import artefacts
from ..config import MiniInceptionConfig, PipelineConfig
from ..datasets import ROIS
from ..models import engine
from ..models.miniinception import GEOMETRY, MiniInception, fold_batchnorm, parameter_count
from ..splits import TRAIN, VALIDATION
from ..storage import Storage, remove_abandoned
from ..training_data import (
    Fitted,
    InitFromError,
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
from . import ModelName, parse_ref
from .common import (
    ModelLoadError,
    PixelDetector,
    load_config,
    save_config,
)

KIND = "miniinception"
WEIGHTS_FILE = "weights.pt"
FINE_TUNABLE = True  # the train step passes init_from / freeze / lr_scale / trip_weights here
CHECKPOINT_PREFIX = "peduncle-ckpt-"  # the best epoch's weights while training, in the temp dir
# a folder whose flock is free is left this long after its last change: its trainer may have
# made it and not locked it yet (microseconds); a killed trainer's goes at the next training
STALE_CHECKPOINT_S = 60.0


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


@dataclass(frozen=True)
class Parent:
    """The stored MiniInception a fine-tune starts from."""

    name: str
    version: str
    path: str
    manifest: dict[str, Any]
    state: dict[str, torch.Tensor]  # its weights (batch norm unfolded, as trained)

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    def facts(self) -> dict[str, Any]:
        """What the child's manifest records of its parent: which model, and what that model
        was trained on (its own datasets, frames and, if it was a fine-tune, its parent's
        facts in turn: with its ref alone, a fine-tune of a fine-tune was scored as held out on
        its grandparent's training data, sweep 20, B2)."""
        m = self.manifest
        ancestry = (m.get("fine_tuning") or {}).get("parent")
        return {
            "name": self.name,
            "version": self.version,
            "ref": self.ref,
            "kind": KIND,
            "cultivar": m.get("cultivar"),
            "seed": m.get("seed"),
            "datasets": m.get("datasets"),
            "learnt_colours": m.get("learnt_colours"),
            "learnt_phashes": m.get("learnt_phashes"),
            "train_frames": m.get("train_frames"),
            "init_from": (ancestry or {}).get("ref"),
            **({"fine_tuning": {"parent": ancestry}} if ancestry else {}),
        }


def load_parent(storage: Storage, ref: str) -> Parent:
    """The MiniInception artefact 'name' (its latest version) or 'name@version', with its
    weights; `InitFromError` (a ValueError, naming it) when there is none, when it is another
    kind of model, or when its weights do not load."""
    name, version = parse_ref(ref)
    path = artefacts.resolve(storage, name, version)
    if path is None:
        raise InitFromError(
            f"cannot fine-tune from {ref}: no such model in "
            f"{storage.location(storage.models_path())}"
        )
    manifest = artefacts.read_manifest(storage, path)
    found = f"{name}@{path.rsplit('/', 1)[-1]}"
    kind = manifest.get("kind")
    if kind is None:
        try:
            kind = ModelName.parse(str(manifest.get("name", name))).kind
        except ValueError:
            kind = "unknown"
    if kind != KIND:
        raise InitFromError(
            f"cannot fine-tune from {found}: it is a {kind} model, and only a {KIND} model "
            f"can be fine-tuned"
        )
    try:
        with storage.local_folder(path) as folder:
            state = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        MiniInception().load_state_dict(state)  # strict: every weight, of the right shape
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise InitFromError(
            f"cannot fine-tune from {found}: its {WEIGHTS_FILE} does not load as MiniInception "
            f"weights ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})"
        ) from exc
    return Parent(name, found.rsplit("@", 1)[1], path, manifest, state)


def weigh_by_trip(
    samples: list[engine.Sample], rows: list[dict], weights: dict[str, float]
) -> dict[str, int]:
    """Give each training sample its trip's weight (1 for trips not in `weights`); the number
    of samples per trip. ValueError for a weighted trip with no training RoI (a typo), and
    `TrainError` when every sample ends up with weight 0."""
    trip_of = {(r["recording_sha256"], r["stamp_ns"], r["pepper_index"]): r["trip"] for r in rows}
    per_trip: dict[str, int] = {}
    for s in samples:
        trip = trip_of[s.key]
        per_trip[trip] = per_trip.get(trip, 0) + 1
        s.weight = weights.get(trip, 1.0)
    unknown = sorted(set(weights) - set(per_trip))
    if unknown:
        raise ValueError(
            f"trip weight for {', '.join(map(repr, unknown))}: no training RoI comes from "
            f"that trip (training trips: {', '.join(sorted(per_trip)) or 'none'})"
        )
    if samples and not any(s.weight for s in samples):
        raise TrainError("every training RoI has trip weight 0: nothing to train on")
    return dict(sorted(per_trip.items()))


def sweep_checkpoints(directory: str | Path | None = None) -> int:
    """Remove the checkpoint folders (`CHECKPOINT_PREFIX`) that killed trainings left in
    `directory` (default: the system temporary folder): those whose flock no live trainer holds,
    unchanged for `STALE_CHECKPOINT_S`. Returns how many were removed."""
    root = Path(directory if directory is not None else tempfile.gettempdir())
    removed = 0
    for p in root.glob(f"{CHECKPOINT_PREFIX}*"):
        if p.is_dir() and not p.is_symlink():
            removed += remove_abandoned(
                str(p), lambda d: shutil.rmtree(d, ignore_errors=True), STALE_CHECKPOINT_S
            )
    return removed


@contextmanager
def checkpoint_folder() -> Iterator[Path]:
    """A temporary folder for the best epoch's checkpoint, removed when training ends, fails or
    is interrupted (Ctrl-C; SIGTERM, which the command line unwinds alike). Its trainer holds
    an flock on it, so that after a SIGKILL, when nothing of this process runs, the next
    training's `sweep_checkpoints` removes it."""
    sweep_checkpoints()
    with tempfile.TemporaryDirectory(prefix=CHECKPOINT_PREFIX) as tmp:
        held = os.open(tmp, os.O_RDONLY)
        try:
            fcntl.flock(held, fcntl.LOCK_EX)  # waits while a sweep looks at it
            yield Path(tmp)
        finally:
            os.close(held)


def fit(
    storage: Storage, cfg: PipelineConfig, request: TrainRequest, progress: TrainProgress
) -> Fitted:
    """Train on the annotated RoI crops of the chosen training frames; keep the epoch with the
    best validation F1. With `request.init_from`: start from that artefact's weights."""
    mcfg = cfg.miniinception
    epochs = request.epochs or mcfg.epochs
    engine.check_freeze(request.freeze)
    parent = None
    if request.init_from is not None:
        progress.stage(f"loading {request.init_from}")
        parent = load_parent(storage, request.init_from)
    progress.stage("selecting frames")
    rows = annotated_rois(storage, request.cultivar, mcfg.include_non_target)
    chosen, available = training_frames(
        rows, request.train_frames, request.seed, request.cultivar, storage
    )
    train_rows = [r for r in rows if r["split"] == TRAIN and frame_key(r) in chosen]
    val_rows = [r for r in rows if r["split"] == VALIDATION]
    progress.stage("reading RoI crops")
    train = load_samples(storage, train_rows, mcfg, keep_crop=False)
    val = load_samples(storage, val_rows, mcfg, keep_crop=True)
    rois_by_trip = weigh_by_trip(train, train_rows, request.trip_weight)
    progress.start(epochs * -(-len(train) // mcfg.batch_size))
    with checkpoint_folder() as ckpt:
        fitted = engine.fit(
            train,
            val,
            mcfg,
            request.seed,
            epochs,
            ckpt,
            on_step=progress.step,
            on_epoch=progress.epoch,
            init_state=parent.state if parent else None,
            freeze_stages=request.freeze,
            lr_scale=request.learning_rate_scale,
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
    # the weights that change the training (trips weighted 1 are the plain loss)
    trip_weights = {t: w for t, w in request.trip_weights if w != 1.0}
    if request.trip_weights:
        manifest["training"]["trip_weights"] = {
            "weights": request.trip_weight,
            "default": 1.0,
            "mechanism": "loss: each labelled pixel's term x its RoI's trip weight",
            "train_rois_by_trip": rois_by_trip,
        }
    if parent is not None:
        manifest["fine_tuning"] = {
            "parent": parent.facts(),
            "freeze": request.freeze,
            "frozen": list(fitted.frozen),
            "lr_scale": request.learning_rate_scale,
            "lr": fitted.lr,
        }

    if val and mcfg.score_bf16 is not False and (mcfg.score_bf16 or engine.native_bf16()):
        progress.stage("checking bf16 scoring against fp32")
        folded = fold_batchnorm(fitted.model.eval())
        with engine.torch_threads(mcfg.threads, deterministic=False):
            manifest["scoring"] = {"bf16": engine.bf16_check(folded, [s.crop for s in val], mcfg)}

    def save(directory: Path) -> None:
        torch.save(fitted.model.state_dict(), directory / WEIGHTS_FILE)
        save_config(directory, cfg)

    version_facts: dict[str, Any] = {
        "data": data["rois"]["content_sha256"],
        "frames": frames["frames_sha256"],
        "config": asdict(mcfg),
        "epochs": epochs,
        "seed": request.seed,
    }
    details: dict[str, Any] = {
        "best_epoch": fitted.best_epoch,
        "parameters": parameter_count(fitted.model),
    }
    # only when used, so a model trained from scratch keeps the version it always had
    if trip_weights:
        version_facts["trip_weights"] = sorted(trip_weights.items())
    if parent is not None:
        version_facts["init_from"] = {
            "name": parent.name,
            "version": parent.version,
            "freeze": request.freeze,
            "lr_scale": request.learning_rate_scale,
        }
        details |= {"init_from": parent.ref, "frozen": list(fitted.frozen)}
    return Fitted(
        save=save,
        version_facts=version_facts,
        manifest=manifest,
        validation=fitted.validation,
        train_frames=len(chosen),
        train_items=len(train),
        items="RoIs",
        detector=MiniInceptionDetector(fold_batchnorm(fitted.model.eval()), mcfg, {}, ""),
        details=details,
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
