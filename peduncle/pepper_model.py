"""The pepper detector's colour model as a stored artefact: fitted on fruit labels, versioned
like the detectors (``models/pepper-hsv/<version>``), loaded by build.

The labels are a simulated trip's ground truth (fruit pixels of each frame); the fit uses the
training recordings' frames and reports pixel precision / recall on the others.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import artefacts
from .codecs import decode_colour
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
    storage: Storage, cfg: PipelineConfig, fruit_labels: str | Path, seed: int = 0
) -> tuple[PepperModel, str]:
    """Fit the HSV naive Bayes on the training recordings' fruit pixels; held-out pixel P/R."""
    try:
        masks = fruit_masks(fruit_labels)
    except TruthError as exc:
        raise PepperModelError(f"fruit labels: {exc}") from exc
    frames = storage.read(
        FRAMES, columns=["cultivar", "trip", "recording", "recording_sha256", "stamp_ns", "colour"]
    )
    splits = {  # by (cultivar, trip, name): another trip's run_000 may be held out
        split_key(r["cultivar"], r["trip"], r["recording"]): r["split"]
        for r in storage.read(
            SPLITS, columns=["cultivar", "trip", "recording", "split"]
        ).to_pylist()
    }
    rng = np.random.default_rng(seed)
    train_x, train_y, held_out, used = [], [], Counts(0, 0, 0), set()
    held = []
    for cultivar, trip, rec, sha, ns, colour in zip(
        *(frames.column(c).to_pylist() for c in frames.column_names), strict=True
    ):
        png = masks.get((rec, ns))
        if png is None:
            continue
        rgb = decode_colour(colour, f"{rec} @ {ns}")
        fruit = fruit_mask(png, f"{rec} @ {ns}")
        hsv = rgb_to_hsv(rgb).reshape(-1, 3)
        if splits.get(split_key(cultivar, trip, rec), TRAIN) == TRAIN:
            used.add(sha)
            train_x.append(hsv)
            train_y.append(fruit.ravel())
        else:
            held.append((hsv, fruit.ravel()))
    if not train_x:
        raise PepperModelError(
            f"fruit labels in {fruit_labels} match no training frame of the frames dataset"
        )
    x, y = np.concatenate(train_x), np.concatenate(train_y)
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
    version = artefacts.content_version(
        {"data": sorted(used), "cfg": asdict(cfg.pepper), "seed": seed}
    )
    manifest = {
        "trained_on": {
            "frames_parts": sorted(used),
            "frames": len(train_x),
            "pixels": int(len(pick)),
            "fruit_labels": str(fruit_labels),
        },
        "config": asdict(cfg.pepper),
        "seed": seed,
        "threshold": model.threshold,
        "held_out": {
            "frames": len(held),
            "precision": held_out.precision,
            "recall": held_out.recall,
            "f1": held_out.f1,
        },
    }
    artefacts.save(storage, PEPPER_MODEL, version, model.save, manifest)
    return model, version


def load_pepper_model(
    storage: Storage, version: str | None = None
) -> tuple[PepperModel, str] | None:
    """The stored pepper model (default: the latest) and its version; None when there is none."""
    path = artefacts.resolve(storage, PEPPER_MODEL, version)
    if path is None:
        return None
    with storage.local_folder(path) as folder:
        model = PepperModel.load(folder)
    return model, artefacts.read_manifest(storage, path)["version"]
