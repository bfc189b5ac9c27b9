"""What a detector is trained on, the same for every detector.

- training data: RoIs / points of the ``train`` split (by recording) that carry annotation;
  validation data: those of the ``validation`` split (the ``test`` split is never read here);
- ``train_frames=N`` takes N training *frames* (not RoIs): the sorted frame keys in a seeded
  permutation, first N, so a smaller set is inside a larger one for the same seed
  (41 and 74 give the paper's MiniInception and MiniInception-Extended);
- ``cultivar`` picks one cultivar's rows, or ``all`` for every cultivar in storage.

Also the pieces of the train step that every detector module uses: the request, the progress
callbacks, the result of a fit, and the facts a manifest records about the data.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from .codecs import decode_colour, decode_png
from .datasets import ROIS
from .detectors import ALL_CULTIVARS
from .hashing import sha256_json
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
    """Training cannot start: no annotated data, too few frames for the request."""


@dataclass(frozen=True)
class TrainRequest:
    cultivar: str = ALL_CULTIVARS
    train_frames: int | None = None  # None: every annotated training frame
    epochs: int | None = None  # iterative detectors only; None: the config's
    seed: int = 0


class TrainProgress:
    """What a training run reports as it goes; the command line (a progress bar) and the flows
    (log lines) override what they show. Every method does nothing by default."""

    def stage(self, text: str) -> None:
        """A stage begins (reading data, fitting, validating)."""

    def start(self, steps: int) -> None:
        """An iterative fit begins: `steps` optimiser steps in all."""

    def step(self, epoch: int, loss: float) -> None:
        """One optimiser step done."""

    def epoch(self, log: Any) -> None:
        """One epoch done (a `peduncle.models.engine.EpochLog`)."""


@dataclass
class Fitted:
    """What a detector's ``fit`` hands back to the train step, which versions and saves it."""

    save: Callable[[Path], None]  # writes the artefact's files into a folder
    version_facts: dict  # what the version hashes (besides the kind and the code version)
    manifest: dict  # the manifest's detector-specific sections (datasets, split, ...)
    validation: dict  # figures on the validation split; the operating threshold
    train_frames: int
    train_items: int
    items: str  # what train_items counts: "RoIs", "sampled points", "pixels"
    detector: Any = None  # the fitted model as a `peduncle.detectors.Detector`, to validate with
    details: dict = field(default_factory=dict)


def cultivar_filter(cultivar: str):
    return None if cultivar == ALL_CULTIVARS else pc.field("cultivar") == cultivar


def and_(a, b):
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


def dataset_facts(name: str, rows: list[dict]) -> dict:
    """The parts (source recordings) and build hashes of the rows used, and a content hash:
    a part's rows are fixed by its key and build hash (the build is deterministic)."""
    parts = sorted({(r["recording_sha256"], r["build_hash"]) for r in rows})
    return {
        "dataset": name,
        "parts": [p[0] for p in parts],
        "build_hashes": sorted({p[1] for p in parts}),
        "rows": len(rows),
        "content_sha256": sha256_json(parts),
    }


def split_facts(rows: list[dict], items: str, count: int) -> dict:
    return {
        "recordings": sorted({r["recording"] for r in rows}),
        "frames": len({frame_key(r) for r in rows}),
        items: count,
    }


def annotated_rois(storage: Storage, cultivar: str, include_non_target: bool) -> list[dict]:
    expr = and_(cultivar_filter(cultivar), pc.field("labels_crop").is_valid())
    expr = expr & pc.field("split").isin([TRAIN, VALIDATION])
    if not include_non_target:
        expr = expr & (pc.field("is_target") == True)  # noqa: E712 - a pyarrow expression
    t = storage.read(ROIS, columns=ROI_COLUMNS, filter=expr)
    return t.to_pylist()


def training_frames(
    rows: list[dict], train_frames: int | None, seed: int, cultivar: str = ALL_CULTIVARS
) -> tuple[set[tuple], int]:
    """The chosen training frames of annotated RoI rows, and how many there were."""
    keys = [frame_key(r) for r in rows if r["split"] == TRAIN]
    if not keys:
        raise TrainError(
            "no annotated training frames"
            + (f" for cultivar {cultivar!r}" if cultivar != ALL_CULTIVARS else "")
            + " (build the rois/points datasets first, from annotated recordings)"
        )
    chosen = select_frames(keys, train_frames, seed)
    return set(chosen), len(set(keys))


def frames_facts(chosen: set[tuple], requested: int | None, available: int) -> dict:
    """The manifest's ``train_frames`` section: which frames were used, out of how many."""
    return {
        "requested": requested,
        "used": len(chosen),
        "available": available,
        "frames_sha256": sha256_json(sorted(chosen)),
        "frames": [list(k) for k in sorted(chosen)],
    }


def labelled_crops(
    storage: Storage, rows: list[dict]
) -> Iterator[tuple[tuple[str, int, int], np.ndarray, np.ndarray]]:
    """(RoI key, RGB crop, label mask) of the annotated RoIs `rows`, in key order."""
    if not rows:
        return
    keys = {(r["recording_sha256"], r["stamp_ns"], r["pepper_index"]) for r in rows}
    t = storage.read(
        ROIS,
        columns=["recording_sha256", "stamp_ns", "pepper_index", "colour_crop", "labels_crop"],
        filter=pc.field("recording_sha256").isin(sorted({k[0] for k in keys})),
    )
    for r in sorted(
        t.to_pylist(), key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
    ):
        key = (r["recording_sha256"], r["stamp_ns"], r["pepper_index"])
        if key not in keys or r["labels_crop"] is None:
            continue
        where = f"RoI {key}"
        yield (
            key,
            decode_colour(r["colour_crop"], where),
            decode_png(r["labels_crop"], np.uint8, f"{where} labels"),
        )
