"""The pepper detector's colour model as a stored artefact: fitted on fruit labels, versioned
like the detectors (``models/pepper-hsv/<version>``), loaded by build.

The labels are the fruit polygons of labelled images (the frames' ``fruit`` column) or a
simulated trip's ground truth (fruit pixels of each frame); the fit uses the training
recordings' frames and reports pixel precision / recall on the others.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from . import artefacts
from .codecs import decode_colour, decode_png
from .config import PipelineConfig
from .datasets import FRAMES, SPLITS
from .metrics import Counts
from .pepper import PepperModel, best_f1_threshold, rgb_to_hsv
from .sim.truth import TruthError, fruit_mask, fruit_masks
from .splits import TRAIN, split_key
from .storage import Storage

PEPPER_MODEL = "pepper-hsv"


class PepperModelError(RuntimeError):
    """The pepper model cannot be trained from the labels given."""


def train_pepper_model(
    storage: Storage,
    cfg: PipelineConfig,
    fruit_labels: str | Path | None = None,
    seed: int = 0,
    splits: dict[str, str] | None = None,
) -> tuple[PepperModel, str]:
    """Fit the HSV naive Bayes on the training recordings' fruit pixels; held-out pixel P/R.
    `splits` (`split_key` -> split), when given, are splits not yet stored, over the stored;
    frames of recordings with no split yet are left out.

    A frame's fruit pixels are its own fruit polygons (the frames dataset's ``fruit`` column,
    from `ingest-images` labels), else the simulator's truth in `fruit_labels` (a trip's
    ground_truth directory) for that recording and stamp.
    """
    try:
        masks = fruit_masks(fruit_labels) if fruit_labels is not None else {}
    except TruthError as exc:
        raise PepperModelError(f"fruit labels: {exc}") from exc
    columns = ["cultivar", "trip", "recording", "recording_sha256", "stamp_ns", "colour", "fruit"]
    frames = storage.read(FRAMES, columns=columns)
    splits = {  # by (cultivar, trip, name): another trip's run_000 may be held out
        split_key(r["cultivar"], r["trip"], r["recording"]): r["split"]
        for r in storage.read(
            SPLITS, columns=["cultivar", "trip", "recording", "split"]
        ).to_pylist()
    } | (splits or {})
    rng = np.random.default_rng(seed)
    train_x, train_y, held_out, used = [], [], Counts(0, 0, 0), set()
    held, labels_digest, polygons = [], hashlib.sha256(), []
    for cultivar, trip, rec, sha, ns, colour, own in zip(
        *(frames.column(c).to_pylist() for c in columns), strict=True
    ):
        where = f"{cultivar}/{trip}/{rec} @ {ns}"
        split = splits.get(split_key(cultivar, trip, rec))
        if split is None:
            # a recording no build has split yet (another trip, built later maybe as test):
            # once taken as training data, and then held out (sweep 17, Y3)
            continue
        if own is not None:
            png, fruit = own, decode_png(own, np.uint8, f"fruit polygons of {where}") > 0
        elif (png := masks.get((rec, ns))) is not None:
            fruit = fruit_mask(png, where)
        else:
            continue
        rgb = decode_colour(colour, where)
        if fruit.shape != rgb.shape[:2]:
            raise PepperModelError(
                f"{where}: fruit labels are {fruit.shape[1]}x{fruit.shape[0]}, "
                f"the frame is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        hsv = rgb_to_hsv(rgb).reshape(-1, 3)
        if split == TRAIN:
            used.add(sha)
            if own is not None:
                polygons.append(_polygons_entry(sha, ns, own))
            labels_digest.update(hashlib.sha256(png).digest())
            train_x.append(hsv)
            train_y.append(fruit.ravel())
        else:
            held.append((hsv, fruit.ravel()))
    if not train_x:
        raise PepperModelError(
            "no training frame has fruit labels: "
            + (f"those in {fruit_labels} match none, and " if fruit_labels is not None else "")
            + "no frame has fruit polygons (ingest-images with fruit regions)"
        )
    x, y = np.concatenate(train_x), np.concatenate(train_y)
    if y.all() or not y.any():
        raise PepperModelError(
            f"the fruit labels of the {len(train_x)} training frame(s) mark "
            + ("every" if y.all() else "no")
            + " pixel as fruit: the pepper model needs both"
        )
    per_class = cfg.pepper.train_pixels // 2
    pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
    pick = np.concatenate(
        [
            rng.choice(pos, min(per_class, len(pos)), replace=False),
            rng.choice(neg, min(per_class, len(neg)), replace=False),
        ]
    )
    # the balanced sample fits the likelihoods; the prior is the true pixel ratio, and the
    # threshold the best pixel F1 over (a sample of) all training pixels
    fitted = PepperModel.fit(x[pick], y[pick], cfg.pepper, threshold=0.0)
    prior = float(np.log(len(pos) / len(neg)))
    sub = rng.choice(len(x), min(len(x), 2_000_000), replace=False)
    scores = prior + fitted.log_odds_hsv(x[sub]) - fitted.log_prior_ratio
    model = PepperModel(fitted.log_ratio, prior, best_f1_threshold(scores, y[sub]), fitted.bins)
    for hsv, fruit in held:
        pred = model.log_odds_hsv(hsv) > model.threshold
        held_out = held_out + Counts(
            int((pred & fruit).sum()), int((pred & ~fruit).sum()), int((~pred & fruit).sum())
        )
    # the labels' digest too: re-ingested images keep their bytes (part key) but not their labels
    version = artefacts.content_version(
        {
            "data": sorted(used),
            "labels": labels_digest.hexdigest(),
            "cfg": asdict(cfg.pepper),
            "seed": seed,
        }
    )
    manifest = {
        "trained_on": {
            "frames_parts": sorted(used),
            "frames": len(train_x),
            "pixels": int(len(pick)),
            "fruit_labels": str(fruit_labels) if fruit_labels is not None else None,
            "labels_sha256": labels_digest.hexdigest(),
            # each training frame's own fruit polygons: `fruit_labels_changed` tells a model
            # trained on labels corrected since (its RoIs come from the old ones)
            "fruit_polygons": sorted(polygons),
        },
        "config": asdict(cfg.pepper),
        "seed": seed,
        # `models` once showed the manifest's mtime (a copied root: the copy's time; sweep 13, U5)
        "trained_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "threshold": model.threshold,
        "held_out": {  # no figures without held-out frames (not zeros)
            "frames": len(held),
            **(
                {"precision": held_out.precision, "recall": held_out.recall, "f1": held_out.f1}
                if held
                else {}
            ),
        },
    }
    artefacts.save(storage, PEPPER_MODEL, version, model.save, manifest)
    return model, version


def _polygons_entry(sha: str, stamp_ns: int, fruit_png: bytes) -> str:
    return f"{sha}:{stamp_ns}:{hashlib.sha256(fruit_png).hexdigest()[:16]}"


def fruit_labels_changed(storage: Storage, manifest: dict) -> list[str]:
    """The recordings (sha256, 12 digits) whose own fruit polygons the pepper model of
    `manifest` trained on have changed since, or are gone (none for a model of the simulator's
    truth, or one whose manifest predates the record)."""
    trained = (manifest.get("trained_on") or {}).get("fruit_polygons")
    if not trained:
        return []
    parts = sorted({entry.split(":", 1)[0] for entry in trained})
    rows = storage.read(
        FRAMES,
        columns=["recording_sha256", "stamp_ns", "fruit"],
        filter=pc.field("recording_sha256").isin(parts),
    ).to_pylist()
    now = {
        _polygons_entry(r["recording_sha256"], r["stamp_ns"], r["fruit"])
        for r in rows
        if r["fruit"]
    }
    stale = {entry.split(":", 1)[0] for entry in set(trained) ^ now}
    return sorted(sha[:12] for sha in stale & set(parts))


def load_pepper_model(
    storage: Storage, version: str | None = None
) -> tuple[PepperModel, str] | None:
    """The stored pepper model (default: the latest) and its version; None when there is none."""
    path = artefacts.resolve(storage, PEPPER_MODEL, version)
    if path is None:
        return None
    manifest = artefacts.read_manifest(storage, path)
    damaged = artefacts.damaged_files(storage, path, manifest)
    if damaged:
        raise ValueError(
            f"pepper model {path}: {'; '.join(damaged)}: build again with --fruit-labels "
            "(it trains the pepper model)"
        )
    with storage.local_folder(path) as folder:
        model = PepperModel.load(folder)
    return model, manifest["version"]
