"""How hard the synthetic scenes are: F1 of trivial rules inside the study's RoI.

If "every green pixel is peduncle" or "every RoI pixel is peduncle" scores well, the scenes are
too easy and any comparison of detectors on them means little.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import cv2
import numpy as np

from ..config import PipelineConfig, RoiConfig
from ..metrics import Counts, counts
from ..roi import roi_from_pepper_box
from .generate import SimFrame, simulate_recording

# "Green": hue 60-170 degrees with some saturation and light; a generous plant-green rule.
GREEN_HUE_DEG = (60.0, 170.0)
GREEN_MIN_SATURATION = 0.15
GREEN_MIN_VALUE = 0.08


def green_pixels(rgb: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hue = hsv[..., 0] * (360.0 / 256.0)
    return (
        (hue >= GREEN_HUE_DEG[0])
        & (hue <= GREEN_HUE_DEG[1])
        & (hsv[..., 1] >= GREEN_MIN_SATURATION * 255)
        & (hsv[..., 2] >= GREEN_MIN_VALUE * 255)
    )


RULES = {
    "every green pixel is peduncle": lambda colour, labels: green_pixels(colour),
    "every RoI pixel is peduncle": lambda colour, labels: np.ones(labels.shape, bool),
}


def trivial_rule_counts(
    frames: Iterable[SimFrame], roi_cfg: RoiConfig = RoiConfig()
) -> dict[str, Counts]:
    """Pooled pixel counts of each trivial rule inside each frame's target RoI."""
    total = {name: Counts(0, 0, 0) for name in RULES}
    for f in frames:
        h, w = f.annotation.shape
        roi = roi_from_pepper_box(f.target_box, w, h, roi_cfg)
        if roi.empty:
            continue
        colour, labels = f.rendered.colour[roi.slices()], f.annotation[roi.slices()]
        for name, rule in RULES.items():
            total[name] = total[name] + counts(rule(colour, labels), labels)
    return total


def hardness(
    cultivars: Iterable[str],
    sites: list[str],
    recordings: int,
    frames_per_recording: int,
    seed: int,
    cfg: PipelineConfig,
    on_frame: Callable[[str], None] | None = None,
) -> dict[str, dict[str, dict]]:
    """{cultivar: {rule: precision, recall, f1, tp, fp, fn}} of the trivial rules on
    `recordings` simulated recordings per cultivar (sites taken in turn); `on_frame(cultivar)`
    after each frame."""
    results = {}
    for cultivar in cultivars:

        def frames(cultivar=cultivar):
            for r in range(recordings):
                for f in simulate_recording(
                    seed,
                    cultivar,
                    sites[r % len(sites)],
                    r,
                    frames_per_recording,
                    cfg.camera,
                    cfg.annotation,
                ):
                    if on_frame:
                        on_frame(cultivar)
                    yield f

        results[cultivar] = {
            name: {
                "precision": v.precision,
                "recall": v.recall,
                "f1": v.f1,
                "tp": v.tp,
                "fp": v.fp,
                "fn": v.fn,
            }
            for name, v in trivial_rule_counts(frames(), cfg.roi).items()
        }
    return results
