"""Region of interest (2D): where the peduncle is searched for, above a detected pepper."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .config import RoiConfig


class Box(NamedTuple):
    """Pixel box, half-open: columns x0..x1-1, rows y0..y1-1."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def empty(self) -> bool:
        return self.width <= 0 or self.height <= 0

    def slices(self) -> tuple[slice, slice]:
        return slice(self.y0, self.y1), slice(self.x0, self.x1)


def mask_box(mask: np.ndarray) -> Box | None:
    """Tight box of the true pixels of a mask, or None if there are none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return Box(int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def roi_from_pepper_box(pepper: Box, width: int, height: int, cfg: RoiConfig = RoiConfig()) -> Box:
    """The study's RoI: the pepper box's width and height (times cfg.scale), its centre shifted
    up by half the pepper box's height; clipped to the image (possibly empty)."""
    w, h = pepper.width * cfg.scale, pepper.height * cfg.scale
    cx = (pepper.x0 + pepper.x1) / 2.0
    cy = (pepper.y0 + pepper.y1) / 2.0 - cfg.shift_up_fraction * pepper.height
    x0, x1 = round(cx - w / 2.0), round(cx + w / 2.0)
    y0, y1 = round(cy - h / 2.0), round(cy + h / 2.0)
    x0, x1 = min(max(x0, 0), width), min(max(x1, 0), width)
    y0, y1 = min(max(y0, 0), height), min(max(y1, 0), height)
    return Box(x0, y0, max(x1, x0), max(y1, y0))
