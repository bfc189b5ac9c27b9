"""Versioned model artefacts: ``<storage>/models/<name>/<version>/`` plus a ``LATEST`` pointer.

A version directory is written under a temporary name and renamed into place when complete, so
a crash never leaves a half-written model that later steps could load. The version is derived
from what the model was trained on and with (a content hash), so retraining on the same inputs
gives the same version.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

MODELS_DIR = "models"
LATEST = "LATEST"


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
    tmp = Path(tempfile.mkdtemp(prefix=f".{version}.", dir=root))
    try:
        write(tmp)
        (tmp / "manifest.json").write_text(
            json.dumps({"name": name, "version": version, **manifest}, indent=2, default=str)
        )
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    pointer = root / f".{LATEST}.tmp"
    pointer.write_text(version + "\n")
    os.replace(pointer, root / LATEST)
    return final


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
