"""A simulated trip's ground truth (``ground_truth/<recording>.parquet``, one row per frame: see
docs/simulator.md), read in one place for the pipeline: the pepper model's fruit labels (build)
and the peduncle / fruit geometry that evaluation scores poses against."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ..codecs import decode_png
from .meshes import FRUIT


class TruthError(ValueError):
    """Ground truth is missing or unreadable; the message names the folder or file."""


def truth_files(directory: str | Path) -> list[Path]:
    files = sorted(Path(directory).glob("*.parquet"))
    if not files:
        raise TruthError(f"ground truth: no Parquet files in {directory}")
    return files


def read_truth(directory: str | Path, columns: list[str]) -> Iterator[tuple[Path, list[dict]]]:
    """(file, rows) for each ground-truth file of `directory`, with the columns asked for
    (`recording` and `stamp_ns` among them). A frame in two files (a copy of one) comes once;
    two files that disagree on a frame raise TruthError naming both: the last once won, unsaid,
    and the count said counted the frame twice (sweep 13, U3)."""
    seen: dict[tuple, tuple[Path, str]] = {}
    for path in truth_files(directory):
        try:
            rows = pq.read_table(path, columns=columns).to_pylist()
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported by name
            raise TruthError(f"ground truth {path}: cannot read ({exc})") from exc
        fresh = []
        for r in rows:
            # the frame is its recording's name and stamp: a copy that differs only in its
            # cultivar column once passed as another frame, and both were stored (sweep 14, V1)
            frame = (r["recording"], r["stamp_ns"])
            value = repr([r[c] for c in columns])  # repr: a NaN equals its copy
            if frame not in seen:
                seen[frame] = (path, value)
                fresh.append(r)
            elif seen[frame][1] != value:
                first = seen[frame][0]
                which = (
                    f"{path.name} gives it twice, with different values"
                    if first == path
                    else f"{first.name} and {path.name} disagree on it"
                )
                raise TruthError(
                    f"ground truth {directory}: frame {r['stamp_ns']} of recording "
                    f"{r['recording']}: {which}; keep one"
                )
        yield path, fresh


def fruit_masks(directory: str | Path) -> dict[tuple[str, int], bytes]:
    """(recording, stamp_ns) -> the frame's part-label PNG (decode with `fruit_mask`)."""
    return {
        (r["recording"], r["stamp_ns"]): r["parts_png"]
        for _, rows in read_truth(directory, ["recording", "stamp_ns", "parts_png"])
        for r in rows
    }


def fruit_mask(parts_png: bytes, where: str) -> np.ndarray:
    """Which pixels are fruit, from a frame's part-label PNG."""
    return decode_png(parts_png, np.uint8, f"fruit labels {where}") == FRUIT


def fruit_boxes(parts_png: bytes, instances_png: bytes, min_pixels: int, where: str) -> list[dict]:
    """The visible fruit of a frame as {x0, y0, x1, y1, pixels} boxes (half-open), one per fruit
    instance with at least `min_pixels` visible pixels (what the pepper detector is asked to
    find), ordered by instance id."""
    fruit = fruit_mask(parts_png, where)
    instances = decode_png(instances_png, np.uint16, f"instances {where}")
    out = []
    for i in np.unique(instances[fruit]):
        rows, cols = np.nonzero(fruit & (instances == i))
        if len(rows) >= min_pixels:
            out.append(
                {
                    "x0": int(cols.min()),
                    "y0": int(rows.min()),
                    "x1": int(cols.max()) + 1,
                    "y1": int(rows.max()) + 1,
                    "pixels": len(rows),
                }
            )
    return out
