"""Statistics of a colour frame, to compare simulated frames with real ones (docs/simulator.md,
"Wide views", lists the figures of the real frames the appearance levels were chosen against).

    from peduncle.sim.realism import frame_statistics
    frame_statistics(rgb, exclude=fruit_mask)  # rgb: (H, W, 3) uint8
"""

from __future__ import annotations

import cv2
import numpy as np

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def flat_noise_sigma(grey: np.ndarray) -> float:
    """Immerkaer's noise estimate (grey levels) over the flattest fifth of the frame (by Sobel
    gradient), away from black and white."""
    g = grey.astype(np.float64)
    lap = cv2.filter2D(g, -1, np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64))
    mag = np.hypot(cv2.Sobel(g, cv2.CV_64F, 1, 0), cv2.Sobel(g, cv2.CV_64F, 0, 1))
    flat = (mag < np.quantile(mag, 0.2)) & (g > 20) & (g < 235)
    flat[:2] = flat[-2:] = False
    flat[:, :2] = flat[:, -2:] = False
    return float(np.sqrt(np.pi / 2) * np.mean(np.abs(lap[flat])) / 6.0) if flat.any() else 0.0


def frame_statistics(rgb: np.ndarray, exclude: np.ndarray | None = None) -> dict:
    """Clipping, brightness, noise, sharpness, plant colour, speckle and JPEG blocking of an
    RGB uint8 frame; `exclude` (bool mask, e.g. the fruit) is left out of the plant pixels.

    - clipped: all three channels >= 250; clipped_any: any channel >= 250
    - luminance: quantiles (5, 25, 50, 75, 95 %) of the grey image (0-255)
    - noise: `flat_noise_sigma`
    - laplacian_var: variance of the grey image's Laplacian; detail_ratio: mean |g - blur_1(g)|
      over mean |g - blur_3(g)| (Gaussian sigma 1 and 3 px): higher is crisper
    - plant_h / plant_s / plant_v: HSV quantiles (H degrees, S and V 0..1) of the plant pixels
      (hue 40-200 degrees, value 0.08-0.95)
    - speckle: the share of plant pixels 18 grey levels above their 9x9 median (pale dots)
    - jpeg_blockiness: mean horizontal step across 8-pixel block borders over the mean step
      elsewhere (1.0: no JPEG blocking)
    """
    rgb = np.ascontiguousarray(rgb)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    h, s, v = hsv[..., 0] * (360.0 / 256.0), hsv[..., 1] / 255.0, hsv[..., 2] / 255.0
    g = grey.astype(np.float64)
    plant = (v > 0.08) & (v < 0.95) & (h > 40) & (h < 200)
    if exclude is not None:
        plant &= ~exclude
    med = cv2.medianBlur(grey, 9).astype(np.float32)
    dx = np.abs(np.diff(g, axis=1))
    inside = np.delete(dx, np.s_[7::8], axis=1)

    def q(x: np.ndarray) -> list[float]:
        return [round(float(a), 3) for a in np.quantile(x, QUANTILES)] if x.size else []

    return {
        "clipped": float((rgb.min(-1) >= 250).mean()),
        "clipped_any": float((rgb.max(-1) >= 250).mean()),
        "luminance": q(g),
        "mean_rgb": [round(float(c), 1) for c in rgb.reshape(-1, 3).mean(0)],
        "noise": flat_noise_sigma(grey),
        "laplacian_var": float(cv2.Laplacian(g, cv2.CV_64F).var()),
        "detail_ratio": float(
            np.mean(np.abs(g - cv2.GaussianBlur(g, (0, 0), 1.0)))
            / max(np.mean(np.abs(g - cv2.GaussianBlur(g, (0, 0), 3.0))), 1e-9)
        ),
        "plant_fraction": float(plant.mean()),
        "plant_h": q(h[plant]),
        "plant_s": q(s[plant]),
        "plant_v": q(v[plant]),
        "speckle": float(
            (plant & (grey.astype(np.float32) - med > 18)).sum() / max(plant.sum(), 1)
        ),
        "jpeg_blockiness": float(dx[:, 7::8].mean() / max(inside.mean(), 1e-9)),
    }
