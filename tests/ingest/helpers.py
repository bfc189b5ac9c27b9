"""What the ingest tests read back: decoded PNGs, frames rows, ingest_errors rows."""

from __future__ import annotations

import cv2
import numpy as np

from peduncle.storage import Storage


def png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def frame_rows(storage: Storage) -> list[dict]:
    t = storage.read("frames")
    return sorted(t.to_pylist(), key=lambda r: (r["recording"], r["stamp_ns"]))


def ingest_errors(storage: Storage) -> list[dict]:
    return storage.read("ingest_errors").to_pylist()
