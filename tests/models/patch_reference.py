"""The original deployment's per-pixel patch mode over a whole crop: the dense mode's reference
in the tests (a test helper, not pipeline code)."""

from __future__ import annotations

import numpy as np
import torch

from peduncle.config import MiniInceptionConfig
from peduncle.models.engine import (
    normalise,
    score_from_logits,
    to_crop_size,
    to_working,
    upsample,
    working_shape,
)
from peduncle.models.miniinception import GEOMETRY, MiniInception
from peduncle.models.patches import patch_logits


@torch.no_grad()
def score_crop_patches(
    model: MiniInception, crop: np.ndarray, cfg: MiniInceptionConfig, stride: int = 1
) -> np.ndarray:
    """Baseline mode over a whole crop. stride=1: every working pixel its own patch (the
    original deployment). stride=8: only the grid pixels, interpolated like the dense mode
    (then the map equals the dense one)."""
    h, w = shape = working_shape(*crop.shape[:2], cfg)
    x = normalise(to_working(crop, shape)[None])[0]
    if stride == 1:
        yy, xx = np.mgrid[0:h, 0:w]
        logits = patch_logits(model, x, np.stack([yy.ravel(), xx.ravel()], 1), cfg.patch_batch)
        per_pixel = logits.T.reshape(1, 2, h, w)
    elif stride == GEOMETRY.stride:
        gh, gw = GEOMETRY.grid(h), GEOMETRY.grid(w)
        half = stride // 2
        yy, xx = np.meshgrid(
            np.arange(gh) * stride + half, np.arange(gw) * stride + half, indexing="ij"
        )
        logits = patch_logits(model, x, np.stack([yy.ravel(), xx.ravel()], 1), cfg.patch_batch)
        per_pixel = upsample(logits.T.reshape(1, 2, gh, gw), h, w)
    else:
        raise ValueError(f"patch stride must be 1 or {GEOMETRY.stride}")
    return to_crop_size(score_from_logits(per_pixel)[0].numpy(), crop.shape[:2])
