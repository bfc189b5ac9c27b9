"""Write the example frames shown in docs/simulator.md (colour | depth | annotation, half size;
a wide view at a third)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from peduncle.sim.generate import simulate_frame, simulate_recording

EXAMPLES = [
    (11, "ducati", "cleveland"),
    (12, "mercuno", "giru"),
    (13, "ducati", "giru"),
    (14, "mercuno", "cleveland"),
]
WIDE_EXAMPLE = (23, "ducati", "cleveland")  # the first frame of a wide recording


def panel(frame, scale: int = 2, depth_max_mm: float = 1200.0) -> np.ndarray:
    r = frame.rendered
    depth = np.clip(r.depth_mm.astype(np.float32) / depth_max_mm * 255, 0, 255).astype(np.uint8)
    depth = cv2.applyColorMap(255 - depth, cv2.COLORMAP_VIRIDIS)[..., ::-1].copy()
    depth[r.depth_mm == 0] = 0
    ann = np.zeros_like(r.colour)
    ann[frame.annotation == 2] = (70, 70, 70)
    ann[frame.annotation == 1] = (255, 40, 40)
    colour = r.colour.copy()
    for box in [f["box"] for f in frame.fruits] or [frame.target_box]:  # wide: every fruit
        x0, y0, x1, y1 = box
        cv2.rectangle(colour, (x0, y0), (x1 - 1, y1 - 1), (255, 255, 255), scale - 1)
    row = np.concatenate([colour, depth, ann], axis=1)
    size = (row.shape[1] // scale, row.shape[0] // scale)
    return cv2.resize(row, size, interpolation=cv2.INTER_AREA)


def main(out: str = "docs/img") -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    for seed, cultivar, site in EXAMPLES:
        frame = simulate_frame(np.random.default_rng(seed), cultivar, site)
        path = Path(out) / f"sim_{cultivar}_{site}.png"
        cv2.imwrite(
            str(path),
            cv2.cvtColor(panel(frame), cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_PNG_COMPRESSION, 9],
        )
        print(path)
    seed, cultivar, site = WIDE_EXAMPLE
    frame = next(simulate_recording(seed, cultivar, site, 0, 1, view="wide"))
    path = Path(out) / f"sim_wide_{cultivar}_{site}.png"
    cv2.imwrite(
        str(path),
        cv2.cvtColor(panel(frame, 3, 2500.0), cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_PNG_COMPRESSION, 9],
    )
    print(path)


if __name__ == "__main__":
    main(*sys.argv[1:])
