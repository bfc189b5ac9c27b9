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

import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from .codecs import decode_colour, decode_png
from .datasets import FRAMES, ROIS
from .detectors import ALL_CULTIVARS, parse_ref
from .hashing import near_phashes, sha256_json
from .names import listed
from .splits import SPLITS, TRAIN, VALIDATION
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


class InitFromError(ValueError):
    """The artefact a fine-tune starts from (`TrainRequest.init_from`) is missing or is not one
    the detector can start from; the message names it."""


# The learning rate of a fine-tune, as a fraction of the config's (`TrainRequest.lr_scale`
# unset). The parent already sits in a good minimum: the one-cycle schedule's full peak (1e-3
# with AdamW) would first throw it out of it, and a small new training set would then overwrite
# what it learnt; a tenth, the usual transfer-learning step down, adapts it instead.
FINE_TUNE_LR_SCALE = 0.1


@dataclass(frozen=True)
class TrainRequest:
    """What to train. The fine-tuning fields (`init_from`, `freeze`, `lr_scale`) and the trip
    weights are for detectors that support them (MiniInception); the train step refuses them
    for the others."""

    cultivar: str = ALL_CULTIVARS
    train_frames: int | None = None  # None: every annotated training frame
    epochs: int | None = None  # iterative detectors only; None: the config's
    seed: int = 0
    init_from: str | None = None  # fine-tune: start from this artefact ('name[@version]')
    freeze: int = 0  # fine-tune: the first N stages of the network keep the parent's weights
    lr_scale: float | None = None  # fine-tune: x the config's lr; None: FINE_TUNE_LR_SCALE
    # (trip, weight) pairs, sorted by trip (a mapping is taken too): the loss weight of the
    # training RoIs from that trip; trips not named weigh 1
    trip_weights: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.epochs is not None and (
            isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 1
        ):  # 0 used to mean "the config's" silently
            raise ValueError(f"epochs must be a whole number >= 1, got {self.epochs!r}")
        if self.init_from is not None:
            if not isinstance(self.init_from, str):
                raise ValueError(
                    f"init_from must be 'name' or 'name@version', not {self.init_from!r}"
                )
            parse_ref(self.init_from)  # ValueError: not name[@version]
        if isinstance(self.freeze, bool) or not isinstance(self.freeze, int) or self.freeze < 0:
            raise ValueError(f"freeze must be a whole number >= 0, got {self.freeze!r}")
        if self.lr_scale is not None:
            if isinstance(self.lr_scale, bool) or not isinstance(self.lr_scale, int | float):
                raise ValueError(f"lr_scale must be a number > 0, got {self.lr_scale!r}")
            if not (math.isfinite(self.lr_scale) and self.lr_scale > 0):
                raise ValueError(f"lr_scale must be a finite number > 0, got {self.lr_scale!r}")
            object.__setattr__(self, "lr_scale", float(self.lr_scale))
        if self.init_from is None and (self.freeze or self.lr_scale is not None):
            raise ValueError("freeze and lr_scale apply to fine-tuning only: give init_from too")
        object.__setattr__(self, "trip_weights", _trip_weights(self.trip_weights))

    @property
    def learning_rate_scale(self) -> float:
        """The factor on the config's learning rate: lr_scale, else FINE_TUNE_LR_SCALE for a
        fine-tune and 1 from scratch."""
        if self.lr_scale is not None:
            return self.lr_scale
        return FINE_TUNE_LR_SCALE if self.init_from is not None else 1.0

    @property
    def trip_weight(self) -> dict[str, float]:
        return dict(self.trip_weights)

    def fine_tuning_options(self) -> list[str]:
        """The options beyond plain training this request uses (for a detector without them)."""
        return [
            flag
            for flag, used in (
                ("init_from", self.init_from is not None),
                ("freeze", bool(self.freeze)),
                ("lr_scale", self.lr_scale is not None),
                ("trip_weights", bool(self.trip_weights)),
            )
            if used
        ]


def _trip_weights(value: object) -> tuple[tuple[str, float], ...]:
    if value is None:
        return ()
    try:
        pairs = list(value.items() if isinstance(value, Mapping) else value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"trip_weights must be (trip, weight) pairs, not {value!r}") from None
    out: dict[str, float] = {}
    for pair in pairs:
        try:
            trip, weight = pair
        except (TypeError, ValueError):
            raise ValueError(f"a trip weight is a (trip, weight) pair, not {pair!r}") from None
        if not isinstance(trip, str) or not trip:
            raise ValueError(f"a trip weight names a trip, not {trip!r}")
        if isinstance(weight, bool) or not isinstance(weight, int | float):
            raise ValueError(f"trip {trip!r}: the weight must be a number, not {weight!r}")
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"trip {trip!r}: the weight must be finite and >= 0, got {weight!r}")
        if trip in out:
            raise ValueError(f"trip {trip!r} is weighted twice")
        out[trip] = float(weight)
    return tuple(sorted(out.items()))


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


def training_recordings(manifest: Mapping[str, Any]) -> set[str]:
    """The recordings (sha256) a model's manifest says it was trained or validated on, its
    fine-tuning parent's included."""
    out: set[str] = set()
    while manifest:
        for facts in (manifest.get("datasets") or {}).values():
            out.update(facts.get("parts") or ())
        manifest = (manifest.get("fine_tuning") or {}).get("parent") or {}
    return out


def learnt_frames(storage: Storage, shas: Iterable[str]) -> dict[str, list]:
    """What a manifest records of the frames a model learnt from, the stored frames of the
    recordings `shas`: their colour digests (`learnt_colours`, `frames.colour_sha256`) and
    perceptual hashes (`learnt_phashes`, `frames.colour_phash`), sorted."""
    shas = set(shas)
    rows = _frames_colours(storage) if shas and storage.keys(FRAMES) else []
    mine = [r for r in rows if r["recording_sha256"] in shas]
    return {
        "learnt_colours": sorted({r["colour_sha256"] for r in mine}),
        "learnt_phashes": sorted(
            {r["colour_phash"] for r in mine if r["colour_phash"] is not None}
        ),
    }


def _frames_colours(storage: Storage) -> list[dict]:
    return storage.read(
        FRAMES,
        columns=["recording_sha256", "colour_sha256", "colour_phash"],
        filter=pc.field("colour_sha256").is_valid(),
    ).to_pylist()


def _copies(rows: list[dict], colours: set[str], phashes: set[int]) -> set[str]:
    """The recordings (sha256) of `rows` (`_frames_colours`) holding a frame whose colour digest
    is one of `colours`, or whose perceptual hash is near one of `phashes`: the frame itself
    (written out as PNG, another encoder) or a lossy copy of it (saved as JPEG: sweep 22, D3)."""
    out = {r["recording_sha256"] for r in rows if r["colour_sha256"] in colours}
    rest = [r for r in rows if r["recording_sha256"] not in out and r["colour_phash"] is not None]
    near = near_phashes([r["colour_phash"] for r in rest], sorted(phashes))
    return out | {r["recording_sha256"] for r, close in zip(rest, near, strict=True) if close}


def held_out_copies(storage: Storage, manifest: Mapping[str, Any]) -> str | None:
    """What a model about to be saved learnt from held-out frames, or None: its training
    recordings' frames that are, pixel for pixel, frames of test or validation recordings
    (images written out from a held-out recording, or the reverse: sweep 19, A7, A9, said only
    by build before and evaluate after). Its figures on those recordings are not held out: its
    validation F1 and thresholds too, when they are validation recordings."""
    facts = manifest.get("datasets") or {}
    own = {sha for f in facts.values() for sha in f.get("parts") or ()}
    if not own or not storage.keys(ROIS) or not storage.keys(FRAMES):
        return None
    rois = storage.read(
        ROIS, columns=["cultivar", "trip", "recording", "recording_sha256", "split"]
    )
    split_of = {r["recording_sha256"]: r for r in rois.to_pylist()}
    rows = _frames_colours(storage)
    split = {sha: r["split"] for sha, r in split_of.items()}
    trained = [
        r
        for r in rows
        if r["recording_sha256"] in own and split.get(r["recording_sha256"]) == TRAIN
    ]
    others = [r for r in rows if split.get(r["recording_sha256"], TRAIN) != TRAIN]
    copies = _copies(
        others,
        {r["colour_sha256"] for r in trained},
        {r["colour_phash"] for r in trained if r["colour_phash"] is not None},
    )
    held = sorted(
        (r["split"], f"{r['cultivar']}/{r['trip']}/{r['recording']}")
        for sha, r in split_of.items()
        if sha in copies
    )
    if not held:
        return None
    return (
        f"{len(held)} held-out recording(s) hold frames this model trained on, pixel for pixel "
        f"or nearly (lossy copies) ({listed([f'{name} ({s})' for s, name in held])}): its "
        "figures on them are not held out (its validation F1 and thresholds neither, where "
        "they are validation recordings); remove the copies and train again"
    )


def learnt_from(storage: Storage, manifest: Mapping[str, Any], shas: Iterable[str]) -> set[str]:
    """Of the recordings `shas` (sha256), those the model learnt from: trained or validated on
    them (the same bytes), or on frames one of theirs is pixel for pixel (`colour_sha256`: a
    recording's frames written out as images, trained on, then the recording ingested as test
    data: sweep 18, Z2, scored as held out). The frames' digests are those its manifest recorded
    at training (`learnt_colours`, its fine-tuning parent's too) and those of its training
    recordings stored now: images saved again since (other bytes) once hid them (sweep 19, A1)."""
    seen, shas = training_recordings(manifest), set(shas)
    out = shas & seen
    if not seen or not shas - out or not storage.keys(FRAMES):
        return out
    rows = _frames_colours(storage)
    mine = [r for r in rows if r["recording_sha256"] in seen]
    learnt = {r["colour_sha256"] for r in mine}
    near = {r["colour_phash"] for r in mine if r["colour_phash"] is not None}
    while manifest:
        learnt.update(manifest.get("learnt_colours") or ())
        near.update(manifest.get("learnt_phashes") or ())
        manifest = (manifest.get("fine_tuning") or {}).get("parent") or {}
    scored = [r for r in rows if r["recording_sha256"] in shas - out]
    return out | _copies(scored, learnt, near)


def data_changed(storage: Storage, manifest: Mapping[str, Any]) -> list[str]:
    """The recordings a model was trained or validated on whose rows are no longer the ones it
    learnt from (rebuilt since: corrected labels, another build or pepper model; or gone), from
    the parts and build hashes its manifest's `dataset_facts` record."""
    out = set()
    for facts in (manifest.get("datasets") or {}).values():
        parts, trained = facts.get("parts") or [], set(facts.get("build_hashes") or ())
        if not parts or not storage.keys(facts["dataset"]):
            out.update(f"{sha[:12]} (no longer stored)" for sha in parts)
            continue
        now = {
            r["recording_sha256"]: r
            for r in storage.read(
                facts["dataset"],
                columns=["recording", "recording_sha256", "build_hash"],
                filter=pc.field("recording_sha256").isin(parts),
            ).to_pylist()
        }
        for sha in parts:
            if sha not in now:
                out.add(f"{sha[:12]} (no longer stored)")
            elif now[sha]["build_hash"] not in trained:
                out.add(now[sha]["recording"])
    return sorted(out)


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


def _no_training_frames(storage: Storage | None, cultivar: str) -> TrainError:
    """Why there is no annotated training frame: nothing built, or every annotated frame held
    out (validation, test), which another build cannot change (a split is never changed)."""
    whose = f" for cultivar {cultivar!r}" if cultivar != ALL_CULTIVARS else ""
    frames: dict[str, set] = {s: set() for s in SPLITS}
    if storage is not None:
        expr = and_(cultivar_filter(cultivar), pc.field("labels_crop").is_valid())
        cols = ["cultivar", "trip", "recording", "stamp_ns", "split"]
        for r in storage.read(ROIS, columns=cols, filter=expr).to_pylist():
            frames.setdefault(r["split"], set()).add(frame_key(r))
    if not any(frames.values()):
        return TrainError(
            f"no annotated training frames{whose} (build the rois/points datasets first, "
            "from annotated recordings)"
        )
    counts = ", ".join(f"{s} {len(f)}" for s, f in frames.items())
    recordings = len({k[:3] for f in frames.values() for k in f})
    return TrainError(
        f"no annotated training frames{whose}: its annotated frames are all held out ("
        f"{counts} frame(s), in {recordings} recording(s)), and a recording's split never "
        "changes: ingest and build another trip"
        + (f" of {cultivar}" if whose else "")
        + " without --split test or validation to give it training frames"
        + (", or train --cultivar all" if whose else "")
    )


def training_frames(
    rows: list[dict],
    train_frames: int | None,
    seed: int,
    cultivar: str = ALL_CULTIVARS,
    storage: Storage | None = None,
) -> tuple[set[tuple], int]:
    """The chosen training frames of annotated RoI rows, and how many there were (`storage`:
    where to tell why there are none)."""
    keys = [frame_key(r) for r in rows if r["split"] == TRAIN]
    if not keys:
        raise _no_training_frames(storage, cultivar)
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
