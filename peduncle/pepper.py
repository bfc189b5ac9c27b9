"""Pepper (capsicum) detection: an HSV naive Bayes colour model, and pepper instances.

The classifier is naive Bayes over the three HSV channels: per class (pepper / not pepper) one
smoothed histogram per channel (hue circular), and the class prior from the training pixels. Its
log-odds is log P(pepper) - log P(other) + sum over channels of the log likelihood ratios; a pixel
or point is pepper when the log-odds exceeds `threshold` (0 = the Bayes decision).

Instances come from the pixel mask after a morphological opening and closing, as connected
components of at least `min_area` pixels. In a close-up eye-in-hand view the robot has moved the
camera to the fruit it will pick, so the target is the large component near the image centre: the
one with the most area weighted by closeness to the centre.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .config import PepperConfig
from .roi import Box

FORMAT_VERSION = 1
MODEL_FILE = "pepper_model.json"


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """uint8 RGB (..., 3) to uint8 HSV with hue over the full 0..255 range (OpenCV HSV_FULL)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    flat = rgb.reshape(-1, 1, 3)
    return cv2.cvtColor(flat, cv2.COLOR_RGB2HSV_FULL).reshape(rgb.shape)


@dataclass(frozen=True)
class PepperModel:
    log_ratio: tuple[np.ndarray, np.ndarray, np.ndarray]  # per channel, 256 entries
    log_prior_ratio: float
    threshold: float = 0.0
    bins: tuple[int, int, int] = (64, 32, 32)

    @classmethod
    def fit(
        cls,
        hsv: np.ndarray,
        is_pepper: np.ndarray,
        cfg: PepperConfig = PepperConfig(),
        threshold: float | None = None,
    ) -> PepperModel:
        """Fit the histograms; `threshold` None picks the log-odds threshold of best pixel F1
        on the training pixels (fruit are a small fraction of a frame, and the Bayes decision
        at 0 trades too much recall for precision)."""
        bins = (cfg.hue_bins, cfg.saturation_bins, cfg.value_bins)
        smoothing = cfg.smoothing
        hsv = np.asarray(hsv, dtype=np.uint8).reshape(-1, 3)
        y = np.asarray(is_pepper, dtype=bool).ravel()
        n_pos, n_neg = int(y.sum()), int((~y).sum())
        if n_pos == 0 or n_neg == 0:
            raise ValueError("pepper model: need both pepper and non-pepper pixels to fit")
        ratios = []
        for c, n_bins in enumerate(bins):
            b = (hsv[:, c].astype(np.int64) * n_bins) >> 8
            pos = np.bincount(b[y], minlength=n_bins) + smoothing
            neg = np.bincount(b[~y], minlength=n_bins) + smoothing
            if c == 0:  # hue is circular: smooth across the wrap
                pos = (pos + np.roll(pos, 1) + np.roll(pos, -1)) / 3
                neg = (neg + np.roll(neg, 1) + np.roll(neg, -1)) / 3
            per_bin = np.log(pos / pos.sum()) - np.log(neg / neg.sum())
            ratios.append(per_bin[(np.arange(256) * n_bins) >> 8].astype(np.float32))
        model = cls(tuple(ratios), float(np.log(n_pos / n_neg)), 0.0, bins)
        if threshold is None:
            threshold = best_f1_threshold(model.log_odds_hsv(hsv), y)
        return cls(model.log_ratio, model.log_prior_ratio, float(threshold), bins)

    def log_odds_hsv(self, hsv: np.ndarray) -> np.ndarray:
        hsv = np.asarray(hsv, dtype=np.uint8)
        h, s, v = self.log_ratio
        return self.log_prior_ratio + h[hsv[..., 0]] + s[hsv[..., 1]] + v[hsv[..., 2]]

    def is_pepper_rgb(self, rgb: np.ndarray) -> np.ndarray:
        """Pepper verdict for an RGB image (H, W, 3) or RGB points (N, 3)."""
        return self.log_odds_hsv(rgb_to_hsv(rgb)) > self.threshold

    # ---- safe persistence: arrays in .npz (no pickle), facts in JSON -------------------------
    def save(self, directory: str | Path) -> None:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        np.savez(d / "weights.npz", h=self.log_ratio[0], s=self.log_ratio[1], v=self.log_ratio[2])
        meta = {
            "format_version": FORMAT_VERSION,
            "log_prior_ratio": self.log_prior_ratio,
            "threshold": self.threshold,
            "bins": list(self.bins),
        }
        (d / MODEL_FILE).write_text(json.dumps(meta, indent=2))

    @classmethod
    def load(cls, directory: str | Path) -> PepperModel:
        d = Path(directory)
        try:
            meta = json.loads((d / MODEL_FILE).read_text())
            with np.load(d / "weights.npz", allow_pickle=False) as w:
                ratios = (w["h"], w["s"], w["v"])
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"pepper model {d}: missing or damaged artefact ({exc})") from exc
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"pepper model {d}: format version {meta.get('format_version')!r}, "
                f"this version reads {FORMAT_VERSION}"
            )
        if any(r.shape != (256,) for r in ratios):
            raise ValueError(f"pepper model {d}: weights have the wrong shape")
        return cls(
            ratios, float(meta["log_prior_ratio"]), float(meta["threshold"]), tuple(meta["bins"])
        )


def best_f1_threshold(scores: np.ndarray, y: np.ndarray, bins: int = 512) -> float:
    """The score threshold with the best F1 (histogram sweep, so it scales to many pixels)."""
    lo, hi = float(scores.min()), float(scores.max())
    if hi <= lo:
        return lo
    edges = np.linspace(lo, hi, bins + 1)
    pos = np.histogram(scores[y], edges)[0][::-1].cumsum()[::-1]  # positives >= edge
    neg = np.histogram(scores[~y], edges)[0][::-1].cumsum()[::-1]
    f1 = 2 * pos / np.maximum(pos + neg + y.sum(), 1)
    return float(edges[:-1][int(np.argmax(f1))])


@dataclass(frozen=True)
class PepperInstance:
    index: int
    box: Box
    area: int
    mask: np.ndarray  # bool, full image
    is_target: bool


def pepper_instances(mask: np.ndarray, cfg: PepperConfig = PepperConfig()) -> list[PepperInstance]:
    """Connected pepper components after a morphological clean-up, ordered by area weighted by
    closeness to the image centre; the first is the target."""
    m = mask.astype(np.uint8)
    if cfg.open_px:
        m = cv2.morphologyEx(
            m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.open_px,) * 2)
        )
    if cfg.close_px:
        m = cv2.morphologyEx(
            m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.close_px,) * 2)
        )
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    found = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if area >= cfg.min_area_px:
            found.append((Box(x, y, x + bw, y + bh), labels == i))
    return rank_instances(found, mask.shape)


def merge_by_depth(
    instances: list[PepperInstance], depth_m: np.ndarray, gap_px: int, max_depth_gap_m: float
) -> list[PepperInstance]:
    """3D support: join components that nearly touch in the image and lie at the same depth
    (one fruit split by a highlight, a shadow or a two-coloured patch), then rank again."""
    n = len(instances)
    if n < 2:
        return instances
    z = []
    for inst in instances:
        d = depth_m[inst.mask]
        d = d[d > 0]
        z.append(float(np.median(d)) if d.size else None)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * gap_px + 1,) * 2)
    grown = [cv2.dilate(inst.mask.astype(np.uint8), kernel).astype(bool) for inst in instances]
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if z[i] is None or z[j] is None or abs(z[i] - z[j]) > max_depth_gap_m:
                continue
            if (grown[i] & instances[j].mask).any():
                parent[root(j)] = root(i)
    groups: dict[int, np.ndarray] = {}
    for i, inst in enumerate(instances):
        r = root(i)
        groups[r] = groups[r] | inst.mask if r in groups else inst.mask.copy()
    if len(groups) == n:
        return instances
    found = []
    for m in groups.values():
        rows, cols = np.nonzero(m)
        found.append(
            (Box(int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1), m)
        )
    return rank_instances(found, depth_m.shape)


def instances_from_boxes(boxes: list[Box], shape: tuple[int, int]) -> list[PepperInstance]:
    """Instances from given pepper boxes (fruit polygons of colour-only frames): box masks."""
    found = []
    for b in boxes:
        m = np.zeros(shape, bool)
        m[b.slices()] = True
        if m.any():
            found.append((b, m))
    return rank_instances(found, shape)


def rank_instances(
    found: list[tuple[Box, np.ndarray]], shape: tuple[int, int]
) -> list[PepperInstance]:
    """Order by area weighted by closeness of the centroid to the image centre; first = target."""
    h, w = shape
    scored = []
    for k, (box, m) in enumerate(found):
        rows, cols = np.nonzero(m)
        d2 = ((cols.mean() - w / 2) / w) ** 2 + ((rows.mean() - h / 2) / h) ** 2
        scored.append((-len(rows) * np.exp(-d2 / 0.08), k, box, m))
    scored.sort(key=lambda t: (t[0], t[1]))
    return [
        PepperInstance(i, box, int(m.sum()), m, i == 0) for i, (_, _, box, m) in enumerate(scored)
    ]
