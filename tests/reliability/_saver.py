"""Saves one model version over and over (a process of the concurrent-save test)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from peduncle import artefacts
from peduncle.storage import Storage


def _write(d: Path) -> None:
    np.savez(d / "svm.npz", w=np.arange(1000.0))


def save_loop(base: str, n: int) -> int:
    for _ in range(n):
        artefacts.save(Storage(base), "pfh-svm-all", "v000000000001", _write, {"kind": "pfh-svm"})
    return n
