"""Training both detectors from the ``rois`` and ``points`` datasets into versioned artefacts.

Thin entry points for the command line (``peduncle train``) and the Prefect flow
(``flows/train.py``). Data selection, the same for both models:

- training data: RoIs / points of the ``train`` split (by recording) that carry annotation;
  validation data: those of the ``validation`` split (the ``test`` split is never read here);
- ``train_frames=N`` takes N training *frames* (not RoIs): the sorted frame keys in a seeded
  permutation, first N, so a smaller set is inside a larger one for the same seed
  (41 and 74 give the paper's MiniInception and MiniInception-Extended);
- ``cultivar`` picks one cultivar's rows, or ``all`` for both.

Each artefact (``<storage>/models/<name>/<version>/``) holds the weights, ``config.json`` (the
whole pipeline config) and ``manifest.json``: the datasets' parts and content hashes, the split,
the training frames, seed, validation metrics, training time and package versions.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import artefacts
from .build import decode_colour, decode_png
from .config import CULTIVARS, MiniInceptionConfig, PipelineConfig
from .features import FPFH_BINS, point_features, roi_features
from .geometry import Intrinsics
from .models import engine
from .models import registry as R
from .models.miniinception import GEOMETRY, MiniInception, parameter_count
from .models.svm import fit_svm
from .roi import Box
from .splits import TRAIN, VALIDATION
from .storage import Storage

ROI_COLUMNS = [
    "cultivar",
    "trip",
    "recording",
    "recording_sha256",
    "stamp_ns",
    "pepper_index",
    "is_target",
    "split",
    "build_hash",
]
POINT_COLUMNS = [
    "cultivar",
    "trip",
    "recording",
    "recording_sha256",
    "stamp_ns",
    "pepper_index",
    "split",
    "build_hash",
    "hsv",
    "label",
    "fpfh",
]


class TrainError(RuntimeError):
    pass


@dataclass
class TrainResult:
    kind: str
    name: str
    version: str
    path: str
    validation: dict
    seconds: float
    train_frames: int
    train_items: int  # RoIs (MiniInception) or sampled points (PFH-SVM)
    details: dict = field(default_factory=dict)

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"


def package_version() -> str:
    try:
        return version("peduncle")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


# ------------------------------------------------------------------------------------ selection


def _cultivar_filter(cultivar: str):
    if cultivar == "all":
        return None
    if cultivar not in CULTIVARS:
        raise ValueError(f"unknown cultivar {cultivar!r} (known: {', '.join(CULTIVARS)}, or all)")
    return pc.field("cultivar") == cultivar


def _and(a, b):
    return b if a is None else a & b


def frame_key(row: dict) -> tuple[str, str, str, int]:
    return (row["cultivar"], row["trip"], row["recording"], int(row["stamp_ns"]))


def select_frames(keys: list[tuple], n: int | None, seed: int) -> list[tuple]:
    """N frames of `keys` (all when n is None), by a seeded permutation of the sorted keys:
    the first n, so for one seed a smaller selection is inside a larger one."""
    keys = sorted(set(keys))
    if n is None:
        return keys
    if n < 1:
        raise ValueError("train_frames must be >= 1")
    if n > len(keys):
        raise TrainError(
            f"--train-frames {n}: only {len(keys)} annotated training frames are available"
        )
    order = np.random.default_rng(seed).permutation(len(keys))
    return sorted(keys[i] for i in order[:n])


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def dataset_facts(name: str, rows: list[dict]) -> dict:
    """The parts (source recordings) and build hashes of the rows used, and a content hash:
    a part's rows are fixed by its key and build hash (the build is deterministic)."""
    parts = sorted({(r["recording_sha256"], r["build_hash"]) for r in rows})
    return {
        "dataset": name,
        "parts": [p[0] for p in parts],
        "build_hashes": sorted({p[1] for p in parts}),
        "rows": len(rows),
        "content_sha256": _hash(parts),
    }


def _split_facts(rows: list[dict], items: str, count: int) -> dict:
    return {
        "recordings": sorted({r["recording"] for r in rows}),
        "frames": len({frame_key(r) for r in rows}),
        items: count,
    }


def _annotated_rois(storage: Storage, cultivar: str, include_non_target: bool) -> list[dict]:
    expr = _and(_cultivar_filter(cultivar), pc.field("labels_crop").is_valid())
    expr = expr & pc.field("split").isin([TRAIN, VALIDATION])
    if not include_non_target:
        expr = expr & (pc.field("is_target") == True)  # noqa: E712 - a pyarrow expression
    t = storage.read("rois", columns=ROI_COLUMNS, filter=expr)
    return t.to_pylist()


def _training_frames(
    rows: list[dict], train_frames: int | None, seed: int
) -> tuple[set[tuple], int]:
    keys = [frame_key(r) for r in rows if r["split"] == TRAIN]
    if not keys:
        raise TrainError("no annotated training frames (build the rois/points datasets first)")
    chosen = select_frames(keys, train_frames, seed)
    return set(chosen), len(set(keys))


# ------------------------------------------------------------------------------------ MiniInception


def _load_samples(
    storage: Storage, rows: list[dict], cfg: MiniInceptionConfig, keep_crop: bool
) -> list[engine.Sample]:
    if not rows:
        return []
    keys = {(r["recording_sha256"], r["stamp_ns"], r["pepper_index"]) for r in rows}
    t = storage.read(
        "rois",
        columns=["recording_sha256", "stamp_ns", "pepper_index", "colour_crop", "labels_crop"],
        filter=pc.field("recording_sha256").isin(sorted({k[0] for k in keys})),
    )
    out = []
    for r in sorted(
        t.to_pylist(), key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
    ):
        key = (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
        if key not in keys or r["labels_crop"] is None:
            continue
        where = f"RoI {key}"
        rgb = decode_colour(r["colour_crop"], where)
        labels = decode_png(r["labels_crop"], np.uint8, f"{where} labels")
        out.append(engine.make_sample(rgb, labels, cfg, keep_crop, key))
    return out


def train_miniinception(
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str = "all",
    train_frames: int | None = None,
    epochs: int | None = None,
    seed: int = 0,
    on_start: Callable[[int], None] | None = None,
    on_step: Callable[[int, float], None] | None = None,
    on_epoch: Callable[[engine.EpochLog], None] | None = None,
) -> TrainResult:
    """Train MiniInception on the annotated RoI crops; save it; return where and how well."""
    start = time.perf_counter()
    mcfg = cfg.miniinception
    epochs = epochs or mcfg.epochs
    rows = _annotated_rois(storage, cultivar, mcfg.include_non_target)
    chosen, available = _training_frames(rows, train_frames, seed)
    train_rows = [r for r in rows if r["split"] == TRAIN and frame_key(r) in chosen]
    val_rows = [r for r in rows if r["split"] == VALIDATION]
    train = _load_samples(storage, train_rows, mcfg, keep_crop=False)
    val = _load_samples(storage, val_rows, mcfg, keep_crop=True)
    if on_start:
        on_start(epochs * -(-len(train) // mcfg.batch_size))
    with tempfile.TemporaryDirectory(prefix="peduncle-ckpt-") as ckpt:
        fitted = engine.fit(
            train, val, mcfg, seed, epochs, Path(ckpt), on_step=on_step, on_epoch=on_epoch
        )
    name = R.model_name(R.MINIINCEPTION, cultivar, train_frames)
    data = {"rois": dataset_facts("rois", train_rows + val_rows)}
    frames_hash = _hash(sorted(chosen))
    version = artefacts.content_version(
        {
            "kind": R.MINIINCEPTION,
            "data": data["rois"]["content_sha256"],
            "frames": frames_hash,
            "config": asdict(mcfg),
            "epochs": epochs,
            "seed": seed,
            "code": package_version(),
        }
    )
    seconds = time.perf_counter() - start
    manifest = {
        "kind": R.MINIINCEPTION,
        "cultivar": cultivar,
        "seed": seed,
        "datasets": data,
        "split": {
            "train": _split_facts(train_rows, "rois", len(train)),
            "validation": _split_facts(val_rows, "rois", len(val)),
        },
        "train_frames": {
            "requested": train_frames,
            "used": len(chosen),
            "available": available,
            "frames_sha256": frames_hash,
            "frames": [list(k) for k in sorted(chosen)],
        },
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
            "class_weights": fitted.class_weights,
            "history": [asdict(h) for h in fitted.history],
            "step_losses": fitted.step_losses,
        },
        "validation": fitted.validation,
        "training_seconds": seconds,
        "trained_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
    }
    path = artefacts.save(
        storage.base,
        name,
        version,
        lambda d: R.save_miniinception(d, fitted.model, cfg),
        manifest,
    )
    return TrainResult(
        R.MINIINCEPTION,
        name,
        version,
        str(path),
        fitted.validation,
        seconds,
        len(chosen),
        len(train),
        {"best_epoch": fitted.best_epoch, "parameters": parameter_count(fitted.model)},
    )


def _versions() -> dict:
    import sklearn
    import torch

    return {
        "peduncle": package_version(),
        "torch": torch.__version__,
        "sklearn": sklearn.__version__,
    }


# ------------------------------------------------------------------------------------ PFH-SVM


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
            "rois",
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
            "frames",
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
    t = storage.read("points", columns=POINT_COLUMNS, filter=expr & pc.field("label").is_valid())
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


def train_pfh_svm(
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str = "all",
    train_frames: int | None = None,
    seed: int = 0,
    on_stage: Callable[[str], None] | None = None,
) -> TrainResult:
    """Fit PFH-SVM on a balanced sample of the annotated training points; validate; save."""
    start = time.perf_counter()
    say = on_stage or (lambda _s: None)
    say("selecting frames")
    rows = _annotated_rois(storage, cultivar, include_non_target=True)
    chosen, available = _training_frames(rows, train_frames, seed)
    base = _cultivar_filter(cultivar)
    say("reading training points")
    x, y, train_rows, lengths = load_points(storage, _and(base, pc.field("split") == TRAIN), cfg)
    keep_row = np.array([frame_key(r) in chosen for r in train_rows], bool)
    if not keep_row.all():  # keep the chosen frames' points only
        keep = np.repeat(keep_row, lengths)
        x, y = x[keep], y[keep]
        train_rows = [r for r, k in zip(train_rows, keep_row, strict=True) if k]
    if not train_rows:
        raise TrainError("no annotated training points (build with depth and annotations)")
    say(f"fitting the SVM ({int((y == 1).sum())} peduncle / {int((y == 2).sum())} other points)")
    fitted = fit_svm(x, y, cfg.svm, seed)
    train_points = {"points": int(len(y)), "positives": int((y == 1).sum())}
    del x, y
    say("scoring validation points")
    xv, yv, val_rows, _ = load_points(storage, _and(base, pc.field("split") == VALIDATION), cfg)
    keepv = (yv == 1) | (yv == 2)
    t0 = time.perf_counter()
    scores = fitted.model.decision_function(xv[keepv], cfg.svm.score_batch, cfg.svm.threads)
    score_s = time.perf_counter() - t0
    validation = engine.pr_summary(scores, yv[keepv]) if len(val_rows) else {}
    if validation:
        validation["points_per_s"] = float(keepv.sum() / max(score_s, 1e-9))
    name = R.model_name(R.PFH_SVM, cultivar, train_frames)
    data = {
        "points": dataset_facts("points", train_rows + val_rows),
        "rois": dataset_facts("rois", rows),  # the annotated RoIs the frames were chosen from
    }
    frames_hash = _hash(sorted(chosen))
    version = artefacts.content_version(
        {
            "kind": R.PFH_SVM,
            "data": data["points"]["content_sha256"],
            "frames": frames_hash,
            "config": asdict(cfg.svm),
            "features": asdict(cfg.features),
            "seed": seed,
            "code": package_version(),
        }
    )
    seconds = time.perf_counter() - start
    manifest = {
        "kind": R.PFH_SVM,
        "cultivar": cultivar,
        "seed": seed,
        "datasets": data,
        "split": {
            "train": {**_split_facts(train_rows, "rois", len(train_rows)), **train_points},
            "validation": {
                **_split_facts(val_rows, "rois", len(val_rows)),
                "points": int(keepv.sum()),
            },
        },
        "train_frames": {
            "requested": train_frames,
            "used": len(chosen),
            "available": available,
            "frames_sha256": frames_hash,
            "frames": [list(k) for k in sorted(chosen)],
        },
        "svm": {
            "best_params": fitted.best_params,
            "cv_average_precision": fitted.cv_score,
            "cv_results": fitted.cv_results,
            "sample_size": fitted.sample_size,
            "support_vectors": int(len(fitted.model.support_vectors)),
            "fit_seconds": fitted.seconds,
        },
        "validation": validation,
        "training_seconds": seconds,
        "trained_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
    }
    path = artefacts.save(
        storage.base, name, version, lambda d: R.save_svm(d, fitted.model, cfg), manifest
    )
    return TrainResult(
        R.PFH_SVM,
        name,
        version,
        str(path),
        validation,
        seconds,
        len(chosen),
        fitted.sample_size,
        {
            "best_params": fitted.best_params,
            "support_vectors": int(len(fitted.model.support_vectors)),
        },
    )


def train(
    kind: str, storage: Storage, cfg: PipelineConfig = PipelineConfig(), **kwargs
) -> TrainResult:
    if kind == R.MINIINCEPTION:
        return train_miniinception(storage, cfg, **kwargs)
    if kind == R.PFH_SVM:
        kwargs.pop("epochs", None)
        return train_pfh_svm(storage, cfg, **kwargs)
    raise ValueError(f"unknown model {kind!r} (known: {', '.join(R.KINDS)})")


__all__ = [
    "MiniInception",
    "TrainError",
    "TrainResult",
    "load_points",
    "select_frames",
    "train",
    "train_miniinception",
    "train_pfh_svm",
]
