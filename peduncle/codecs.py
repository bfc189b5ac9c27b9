"""Image codecs of the datasets: colour as PNG/JPEG, depth (uint16 mm) and label masks as PNG."""

from __future__ import annotations

import struct

import cv2
import numpy as np
from isal import isal_zlib

PNG_COMPRESSION = 1  # deflate level: ISA-L's 0..3 for 8/16-bit grey and colour, zlib's 0..9 else

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_SUB = 1  # the row filter: each byte minus the same byte of the pixel to its left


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


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    crc = isal_zlib.crc32(data, isal_zlib.crc32(kind)) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def _fast_png(image: np.ndarray, level: int) -> bytes:
    """A standard PNG (SUB-filtered rows, one IDAT) deflated by ISA-L: on a 640x480 frame
    about 3x faster than libpng with zlib at level 1, 2-7 % larger. 3 channels are BGR, as
    for cv2.imencode."""
    h, w = image.shape[:2]
    channels = 1 if image.ndim == 2 else 3
    if channels == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    bits = 8 * image.dtype.itemsize
    raw = np.ascontiguousarray(image, image.dtype.newbyteorder(">")).view(np.uint8).reshape(h, -1)
    bpp = channels * image.dtype.itemsize
    rows = np.empty((h, raw.shape[1] + 1), np.uint8)
    rows[:, 0] = _PNG_SUB
    rows[:, 1 : 1 + bpp] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=rows[:, 1 + bpp :])  # wraps mod 256
    header = struct.pack(">IIBBBBB", w, h, bits, 0 if channels == 1 else 2, 0, 0, 0)
    return b"".join(
        [
            _PNG_SIGNATURE,
            _png_chunk(b"IHDR", header),
            _png_chunk(b"IDAT", isal_zlib.compress(rows, min(max(level, 0), 3))),
            _png_chunk(b"IEND", b""),
        ]
    )


def encode_png(image: np.ndarray, level: int = PNG_COMPRESSION) -> bytes:
    """Lossless PNG of a uint8/uint16 image (grey, or BGR as cv2 takes it). The encode is the
    ingest's bottleneck: grey and 3-channel images go through `_fast_png`, others through
    libpng (cv2)."""
    image = np.asarray(image)
    fast = image.dtype in (np.uint8, np.uint16) and (
        image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)
    )
    if fast and image.size:
        return _fast_png(image, level)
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
