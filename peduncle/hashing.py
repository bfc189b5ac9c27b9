"""Content hashes: the one way the pipeline names what it derived from what.

Part keys, build/detect hashes and model versions are all sha256 digests, so a rerun on the same
inputs lands on the same names (and replaces rows instead of adding them).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def sha256_text(text: str, length: int | None = None) -> str:
    """The hex sha256 of a string's UTF-8 bytes, cut to `length` digits when given."""
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def sha256_json(facts: Any, length: int | None = None) -> str:
    """The hex sha256 of JSON-able facts (keys sorted; anything else by its str)."""
    return sha256_text(json.dumps(facts, sort_keys=True, default=str), length)


def json_safe(value: Any) -> Any:
    """Floats that JSON (and a report's template) can hold: NaN and infinities as None,
    recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def rows_sha256(rows: list[dict], skip: frozenset[str] = frozenset()) -> str:
    """The hex sha256 of dataset rows in any order, less the `skip` columns (`json_safe`, so
    rows read back and the same rows made JSON-safe hash alike): whether a report was made
    from the rows stored now."""
    return sha256_json(
        sorted(sha256_json(json_safe({k: v for k, v in r.items() if k not in skip})) for r in rows)
    )


def bytes_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def pixels_sha256(colour: bytes, depth: bytes | None) -> str:
    """16 hex digits of the sha256 of a frame's stored colour and depth bytes (frames'
    `pixels_sha256`), each length-prefixed so that no two pairs give one digest."""
    h = hashlib.sha256()
    for data in (colour, depth or b""):
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:16]


def colour_sha256(image: np.ndarray) -> str | None:
    """16 hex digits of the sha256 of a colour image's decoded pixels (frames' `colour_sha256`),
    as 3-channel 8-bit BGR whatever it was stored as: the same frame ingested as a recording's
    frame and as a colour image (written out as PNG by another encoder) has one digest, whose
    bytes differ. None for an image of one colour (a lens cap, a camera starting up): such
    frames of unrelated recordings are alike and say nothing of where they came from."""
    if image.dtype == np.uint16:  # as cv2.IMREAD_COLOR reads a 16-bit image
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2 or image.shape[2] == 1:
        image = np.repeat(image.reshape(image.shape[0], image.shape[1], 1), 3, axis=2)
    elif image.shape[2] == 4:
        image = image[:, :, :3]
    image = np.ascontiguousarray(image)
    flat = image.reshape(-1)
    if np.array_equal(flat[3:], flat[:-3]):  # every pixel the one before it: one colour
        return None
    h = hashlib.sha256()
    h.update(np.asarray(image.shape, "<i8").tobytes())
    h.update(image.data)
    return h.hexdigest()[:16]


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
