"""The original deployment's patch-by-patch scoring: one R x R patch per pixel through the
network's fully connected layer. Kept as the benchmarks' baseline for the dense mode (and, in the
tests, as its reference: at the grid pixels both give the same logits)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .miniinception import GEOMETRY, MiniInception


@torch.no_grad()
def patch_logits(
    model: MiniInception,
    x: torch.Tensor,
    pixels: np.ndarray,
    batch: int = 64,
) -> torch.Tensor:
    """Baseline mode: logits (n, 2) of working pixels (n, 2 rows/cols) of one normalised image
    (3, S, S), one R x R patch per pixel, through the fully connected layer as a matrix."""
    model.eval()
    r, half = GEOMETRY.receptive_field, GEOMETRY.stride // 2
    # pixel y's window starts at dense-padded row y - half; pad `half` more so it is row y here
    before = GEOMETRY.pad_before + half
    padded = F.pad(x, (before, r, before, r))
    out = []
    for i in range(0, len(pixels), batch):
        patches = torch.stack([padded[:, y : y + r, c : c + r] for y, c in pixels[i : i + batch]])
        out.append(model.classify_patches(patches.contiguous(memory_format=torch.channels_last)))
    return torch.cat(out) if out else torch.zeros((0, 2))
