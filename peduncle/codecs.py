"""Image codecs of the datasets: colour as PNG/JPEG, depth (uint16 mm) and label masks as PNG."""

from __future__ import annotations

import cv2
import numpy as np

PNG_COMPRESSION = 1  # fast: the encode is the ingest's bottleneck; PNG level 1 is ~2x level 3


class CodecError(ValueError):
    """An image does not encode or decode as expected; the message names where it came from."""


def png_params(level: int = PNG_COMPRESSION) -> list[int]:
    """cv2.imencode PNG parameters: zlib level `level` with the RLE strategy and the SUB row
    filter (measured here on 640x480 frames: about 2x faster than libpng's default adaptive
    filtering at the same level, and smaller)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if hasattr(cv2, "IMWRITE_PNG_STRATEGY_RLE"):
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER_SUB"):
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    return params


def encode_png(image: np.ndarray, level: int = PNG_COMPRESSION) -> bytes:
    ok, buf = cv2.imencode(".png", image, png_params(level))
    if not ok:
        raise CodecError("PNG encoding failed")
    return buf.tobytes()


def decode_colour(data: bytes, where: str = "frame") -> np.ndarray:
    """RGB uint8 (H, W, 3) of PNG/JPEG bytes."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CodecError(f"{where}: colour image does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_png(data: bytes, dtype: type, where: str) -> np.ndarray:
    """A single-channel PNG of `dtype` (depth: uint16, labels: uint8)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != dtype:
        raise CodecError(f"{where}: expected a single-channel {np.dtype(dtype).name} PNG")
    return img
