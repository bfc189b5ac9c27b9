"""Pieces the detector modules share: artefact files, manifests, scoring by pixel maps."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..codecs import decode_colour
from ..config import PipelineConfig
from ..roi import Box
from . import Scores

CONFIG_FILE = "config.json"


class ModelLoadError(ValueError):
    """A stored artefact cannot be loaded (missing files, another format, damaged); the
    message names the artefact's folder."""


def save_config(directory: Path, cfg: PipelineConfig) -> None:
    """The whole pipeline config beside the weights: the model is used as it was trained."""
    (directory / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=2))


# fields renamed since models were first saved: (section, old name) -> (new name, scale)
RENAMED_FIELDS = {("ingest", "pair_tolerance_ns"): ("pair_tolerance_ms", 1e-6)}


def load_config(folder: Path) -> PipelineConfig:
    data = json.loads((folder / CONFIG_FILE).read_text())
    if isinstance(data.get("miniinception"), dict):
        # saved before `resize` existed: those models were trained on stretched crops
        data["miniinception"].setdefault("resize", "stretch")
    for (section, old), (new, scale) in RENAMED_FIELDS.items():
        block = data.get(section)
        if isinstance(block, dict) and old in block:  # a model saved before the rename
            value = block.pop(old)
            block.setdefault(new, value * scale if isinstance(value, int | float) else value)
    return PipelineConfig.from_dict(data)


def validation_threshold(manifest: dict) -> float | None:
    return manifest.get("validation", {}).get("threshold")


class StoredDetector:
    """What every detector reads from its manifest: the thresholds chosen on validation."""

    manifest: dict

    @property
    def threshold(self) -> float | None:
        """The raw operating threshold (0..1 scale)."""
        return validation_threshold(self.manifest)

    @property
    def filtered_threshold(self) -> float | None:
        """The operating threshold through the filter (0..1 scale): the one of best filtered F1
        on validation (None for models trained before it was chosen)."""
        return self.manifest.get("validation", {}).get("filtered_threshold")


class PixelDetector(StoredDetector):
    """A detector that scores a RoI's colour crop per pixel (`score_crops`); its points take
    their pixels' scores."""

    def score_crops(self, crops: list[np.ndarray]) -> list[np.ndarray]:
        raise NotImplementedError

    def score(self, rois: list[dict], points: dict[tuple[int, int], dict]) -> Scores:
        return score_by_pixels(rois, points, self.score_crops)


def sigmoid(x: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-np.asarray(x, np.float64)))).astype(np.float32)


def crops_of(rois: list[dict]) -> list[np.ndarray]:
    return [decode_colour(r["colour_crop"], f"{r['recording']} @ {r['stamp_ns']}") for r in rois]


def score_by_pixels(
    rois: list[dict],
    points: dict[tuple[int, int], dict],
    score_crops: Callable[[list[np.ndarray]], list[np.ndarray]],
) -> Scores:
    """Score each RoI's colour crop per pixel, then read the scores off at the RoI's points
    (RoIs without points keep the pixel map). Time is shared out by pixel count."""
    crops = crops_of(rois)
    t0 = time.perf_counter()
    maps = score_crops(crops) if crops else []
    total = time.perf_counter() - t0
    n_px = sum(c.shape[0] * c.shape[1] for c in crops) or 1
    out = Scores({}, {}, {})
    for r, crop, m in zip(rois, crops, maps, strict=True):
        key = (r["stamp_ns"], r["pepper_index"])
        out.seconds[key] = total * crop.shape[0] * crop.shape[1] / n_px
        p = points.get(key)
        if p is None:
            out.pixels[key] = m
            continue
        b = Box(**r["roi_box"])
        rows = np.asarray(p["pixel_row"]) - b.y0
        cols = np.asarray(p["pixel_col"]) - b.x0
        out.points[key] = m[rows, cols].astype(np.float32)
    return out
