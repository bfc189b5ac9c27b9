"""Versioned model artefacts: ``<root>/models/<name>/<version>/`` plus a ``LATEST`` pointer.

The version is derived from what the model was trained on and with (a content hash), so
retraining on the same inputs gives the same version. A version counts as present only once its
``manifest.json`` is there, and that file is written last.

Local roots: a version is written into a temporary folder beside it and renamed into place, so a
crash never leaves a half-written model that later steps could load. The writer holds an
``flock`` on its temporary folder while it writes; the next save of the same model deletes the
temporary folders whose lock is free (their writer died). Creating the temporary folder, that
clean-up and the commit (rename into place, LATEST) run under the model's lock
(``models/.locks/<name>.lock``), so two processes saving one model do not trip over each other.

URL roots (object stores have no rename of folders): the files are written to a local temporary
folder, then, under the model's lock (a lock object on S3 roots: `Storage.lock`), uploaded one by
one with the manifest last, and LATEST is replaced; a crash leaves a version without a manifest,
which is invisible and overwritten by the next save. Nothing of the model stays on the local disk.

The manifest lists each file's sha256 (``files``): a file truncated or replaced by hand is
named (`damaged_files`) by ``peduncle models`` and by loading, not read as a model.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .hashing import file_sha256, sha256_json
from .storage import MODELS, Storage, check_name, remove_abandoned

LATEST = "LATEST"
MANIFEST = "manifest.json"
FILES = "files"  # the manifest's {relative path: sha256} of the version's other files


def content_version(facts: Any) -> str:
    """A short, stable version string from JSON-able facts."""
    return "v" + sha256_json(facts, 12)


def save(
    storage: Storage,
    name: str,
    version: str,
    write: Callable[[Path], None],
    manifest: dict[str, Any],
) -> str:
    """Write an artefact with `write(local_folder)` and its manifest; point LATEST at it.
    Returns the version's folder as the user names it (`Storage.location`: a URL on URL
    roots, which `Storage`'s methods also take)."""
    check_name("model name", name)
    check_name("model version", version)
    head = {"name": name, "version": version, **manifest}

    def manifest_bytes(folder: Path) -> bytes:  # after `write`: with its files' digests
        files = {
            f.relative_to(folder).as_posix(): file_sha256(f)
            for f in sorted(folder.rglob("*"))
            if f.is_file()
        }
        return json.dumps({**head, FILES: files}, indent=2, default=str).encode()

    if storage.local:
        return _save_local(storage, name, version, write, manifest_bytes)
    final = storage.models_path(name, version)
    with tempfile.TemporaryDirectory(prefix="peduncle-model-") as tmp:
        write(Path(tmp))
        manifest_of_tmp = manifest_bytes(Path(tmp))
        # two saves of one model (the same version, or LATEST) take turns, as on a local root
        with storage.lock(MODELS, name):
            storage.delete_file(f"{final}/{MANIFEST}")  # the old version is gone before it changes
            for f in sorted(p for p in Path(tmp).rglob("*") if p.is_file()):
                storage.write_bytes(f"{final}/{f.relative_to(tmp).as_posix()}", f.read_bytes())
            storage.write_bytes(f"{final}/{MANIFEST}", manifest_of_tmp)
            storage.write_bytes(storage.models_path(name, LATEST), (version + "\n").encode())
    return storage.location(final)


def _save_local(
    storage: Storage,
    name: str,
    version: str,
    write: Callable[[Path], None],
    manifest: Callable[[Path], bytes],
) -> str:
    root = Path(storage.models_path(name))
    root.mkdir(parents=True, exist_ok=True)
    final = root / version
    old = root / f".{version}.old.{uuid.uuid4().hex[:8]}"
    with storage.lock(MODELS, name):
        _sweep(root)
        tmp = Path(tempfile.mkdtemp(prefix=f".{version}.", dir=root))
        held = os.open(tmp, os.O_RDONLY)
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        write(tmp)
        (tmp / MANIFEST).write_bytes(manifest(tmp))
        with storage.lock(MODELS, name):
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
    return str(final)


def _sweep(root: Path) -> None:
    """Under the model's lock: delete what dead writers left (temporary version folders nobody
    holds a lock on, a pointer's temporary file)."""
    for p in root.iterdir():
        if not p.name.startswith("."):
            continue
        if not p.is_dir():
            p.unlink(missing_ok=True)  # .LATEST.tmp: only written under the lock
            continue
        remove_abandoned(str(p), lambda d: shutil.rmtree(d, ignore_errors=True))


def resolve(storage: Storage, name: str, version: str | None = None) -> str | None:
    """The folder of `name`'s `version` (default: the latest), or None when there is none."""
    check_name("model name", name)
    if version is None:
        try:
            version = storage.read_bytes(storage.models_path(name, LATEST)).decode().strip()
            check_name("model version", version)
        except (OSError, UnicodeDecodeError, ValueError):
            return None  # no LATEST, or one that names no version: no latest version
    path = storage.models_path(name, check_name("model version", version))
    return path if storage.is_file(f"{path}/{MANIFEST}") else None


def damaged_files(storage: Storage, path: str, manifest: dict[str, Any]) -> list[str]:
    """What is wrong with the files the manifest lists ("svm.npz: missing", "...: its bytes
    differ from the manifest's (truncated or replaced)"); [] for a manifest from before
    `FILES` was recorded."""
    files = manifest.get(FILES) or {}
    if not isinstance(files, dict):
        return [f"the manifest's {FILES!r} is not a table of file digests"]
    out = []
    for rel, digest in sorted(files.items()):
        try:
            data = storage.read_bytes(f"{path}/{rel}")
        except OSError:
            out.append(f"{rel}: missing")
            continue
        if hashlib.sha256(data).hexdigest() != digest:
            out.append(f"{rel}: its bytes differ from the manifest's (truncated or replaced)")
    return out


def read_manifest(storage: Storage, path: str) -> dict[str, Any]:
    try:
        return json.loads(storage.read_bytes(f"{path}/{MANIFEST}"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"model artefact {path}: unreadable manifest ({exc})") from exc
