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

import cv2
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


def _bgr8(image: np.ndarray) -> np.ndarray | None:
    """A colour image as contiguous 3-channel 8-bit BGR, whatever it was stored as (None for an
    image of one colour: a lens cap, a camera starting up; such frames of unrelated recordings
    are alike and say nothing of where they came from)."""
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
    return image


def colour_sha256(image: np.ndarray) -> str | None:
    """16 hex digits of the sha256 of a colour image's decoded pixels (frames' `colour_sha256`),
    as 3-channel 8-bit BGR: the same frame ingested as a recording's frame and as a colour image
    (written out as PNG by another encoder) has one digest, whose bytes differ. None for an
    image of one colour."""
    image = _bgr8(image)
    if image is None:
        return None
    h = hashlib.sha256()
    h.update(np.asarray(image.shape, "<i8").tobytes())
    h.update(image.data)
    return h.hexdigest()[:16]


# a lossy copy of a frame (JPEG at quality 60-97, half the size) stays within 2 bits of its
# perceptual hash; distinct frames of a simulated trip, even of one recording, differ by 18 or more
PHASH_NEAR_BITS = 4


def colour_phash(image: np.ndarray) -> int | None:
    """A 64-bit perceptual hash of a colour image (frames' `colour_phash`, as a signed int64):
    the signs of its grey image's 8x8 lowest DCT frequencies against their median, at 32x32.
    A frame saved as JPEG, or resized, keeps it within `PHASH_NEAR_BITS` bits, where its
    sha256 changes: `near_phashes` finds such copies. None for an image of one colour."""
    image = _bgr8(image)
    if image is None:
        return None
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    low = cv2.dct(cv2.resize(grey, (32, 32), interpolation=cv2.INTER_AREA))[:8, :8].reshape(-1)
    bits = np.packbits(low > np.median(low[1:]))  # the DC term is the mean: not in the median
    return int(bits.view(">i8")[0])


_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


def near_phashes(
    candidates: list[int], known: list[int], bits: int = PHASH_NEAR_BITS
) -> list[bool]:
    """For each of `candidates` (`colour_phash` values), whether one of `known` is within
    `bits` bits of it (in blocks: a season's frames against a model's thousands)."""
    if not candidates or not known:
        return [False] * len(candidates)
    k = np.asarray(known, np.int64).view(np.uint64)
    out = []
    step = max(1, (1 << 22) // len(k))
    c = np.asarray(candidates, np.int64).view(np.uint64)
    for i in range(0, len(c), step):
        x = np.bitwise_xor.outer(c[i : i + step], k)
        distance = _POPCOUNT[x.view(np.uint8)].reshape(*x.shape, 8).sum(-1, dtype=np.int32)
        out += (distance <= bits).any(axis=1).tolist()
    return out


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
