"""Small labelled colour images, as a team's own VIA export: leafy-green frames, each with red
fruit squares (fruit polygons) and a thin dark stalk above each (peduncle polygons)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

HEADER = (
    "filename,file_size,file_attributes,region_count,region_id,"
    "region_shape_attributes,region_attributes\n"
)


def _csv_json(value: dict) -> str:
    return '"' + json.dumps(value).replace('"', '""') + '"'


def write_labelled_images(
    folder: Path,
    n: int,
    *,
    fruit_kind: str = "fruit",
    shift: int = 0,
    seed: int = 0,
    leaf_bgr: tuple[int, int, int] = (40, 140, 50),
    prefix: str = "im",
) -> Path:
    """n images `<prefix><i>.png` (96x128) and their `labels.csv`; `shift` moves the fruit
    polygons off the fruit (other labels for the same bytes), `fruit_kind` names the fruit
    regions' type (anything but "fruit" leaves the images without fruit labels)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    rows = [HEADER]
    for i in range(n):
        img = np.empty((96, 128, 3), np.uint8)
        img[...] = leaf_bgr
        img = np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)
        x0, y0 = 30 + 10 * (i % 5), 40
        img[y0 : y0 + 40, x0 : x0 + 40] = (30, 30, 200)  # BGR red fruit
        img[y0 - 25 : y0, x0 + 18 : x0 + 22] = (20, 90, 30)  # the stalk above it
        cv2.imwrite(str(folder / f"{prefix}{i}.png"), img)
        name = f"{prefix}{i}.png"
        fruit = {
            "name": "polygon",
            "all_points_x": [x0 + shift, x0 + 39 + shift, x0 + 39 + shift, x0 + shift],
            "all_points_y": [y0, y0, y0 + 39, y0 + 39],
        }
        stalk = {
            "name": "polygon",
            "all_points_x": [x0 + 18, x0 + 21, x0 + 21, x0 + 18],
            "all_points_y": [y0 - 25, y0 - 25, y0 - 1, y0 - 1],
        }
        for rid, (shape, kind) in enumerate(((fruit, fruit_kind), (stalk, "peduncle"))):
            rows.append(f"{name},1,{{}},2,{rid},{_csv_json(shape)},{_csv_json({'Type': kind})}\n")
    (folder / "labels.csv").write_text("".join(rows))
    return folder
