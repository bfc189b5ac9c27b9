"""Versioned model artefacts: ``<storage>/models/<name>/<version>/`` plus a ``LATEST`` pointer.

A version directory is written under a temporary name and renamed into place when complete, so
a crash never leaves a half-written model that later steps could load. The version is derived
from what the model was trained on and with (a content hash), so retraining on the same inputs
gives the same version.

The writer holds an ``flock`` on its temporary directory while it writes; the next save of the
same model deletes the temporary directories whose lock is free (their writer died) and a
pointer's temporary file. Creating the temporary directory, that clean-up and the commit (rename
into place, LATEST) run under ``models/.locks/<name>.lock``, so two processes saving the same
model at once do not trip over each other.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .storage import remove_abandoned

MODELS_DIR = "models"
LATEST = "LATEST"
LOCKS_DIR = ".locks"


def models_root(storage_base: str) -> Path:
    if "://" in storage_base and not storage_base.startswith("file://"):
        raise ValueError(f"model artefacts need a local storage root for now, got {storage_base!r}")
    return Path(storage_base.removeprefix("file://")) / MODELS_DIR


def content_version(facts: Any) -> str:
    """A short, stable version string from JSON-able facts."""
    blob = json.dumps(facts, sort_keys=True, default=str).encode()
    return "v" + hashlib.sha256(blob).hexdigest()[:12]


def save(
    storage_base: str,
    name: str,
    version: str,
    write: Callable[[Path], None],
    manifest: dict[str, Any],
) -> Path:
    """Write an artefact with `write(directory)` and its manifest; point LATEST at it."""
    root = models_root(storage_base) / _safe_part("name", name)
    _safe_part("version", version)
    root.mkdir(parents=True, exist_ok=True)
    final = root / version
    old = root / f".{version}.old.{uuid.uuid4().hex[:8]}"
    with _lock(root):
        _sweep(root)
        tmp = Path(tempfile.mkdtemp(prefix=f".{version}.", dir=root))
        held = os.open(tmp, os.O_RDONLY)
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        write(tmp)
        (tmp / "manifest.json").write_text(
            json.dumps({"name": name, "version": version, **manifest}, indent=2, default=str)
        )
        with _lock(root):
            if final.exists():  # moved aside, not deleted: the version is missing for an instant
                os.replace(final, old)
            os.replace(tmp, final)
            pointer = root / f".{LATEST}.tmp"
            pointer.write_text(version + "\n")
            os.replace(pointer, root / LATEST)
    finally:
        os.close(held)
        for leftover in (tmp, old):
            if leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)
    return final


@contextmanager
def _lock(root: Path) -> Iterator[None]:
    """Exclusive lock of one model's folder (`root`: models/<name>)."""
    directory = root.parent / LOCKS_DIR
    directory.mkdir(exist_ok=True)
    fd = os.open(directory / f"{root.name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _sweep(root: Path) -> None:
    """Under the model's lock: delete what dead writers left (temporary version directories
    nobody holds a lock on, a pointer's temporary file)."""
    for p in root.iterdir():
        if not p.name.startswith("."):
            continue
        if not p.is_dir():
            p.unlink(missing_ok=True)  # .LATEST.tmp: only written under the lock
            continue
        remove_abandoned(str(p), lambda d: shutil.rmtree(d, ignore_errors=True))


def _safe_part(what: str, value: str) -> str:
    """A model name or version as one directory name (nothing that leads outside models/)."""
    if not value or "/" in value or "\\" in value or value.startswith(".") or "\0" in value:
        raise ValueError(f"bad model {what} {value!r}")
    return value


def resolve(storage_base: str, name: str, version: str | None = None) -> Path | None:
    """The directory of `name`'s `version` (default: the latest), or None when there is none."""
    root = models_root(storage_base) / _safe_part("name", name)
    if version is None:
        try:
            version = (root / LATEST).read_text().strip()
        except OSError:
            return None
    path = root / _safe_part("version", version)
    return path if (path / "manifest.json").is_file() else None


def read_manifest(path: Path) -> dict[str, Any]:
    try:
        return json.loads((path / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"model artefact {path}: unreadable manifest ({exc})") from exc
