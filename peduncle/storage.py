"""The storage root and everything under it: datasets, model artefacts, reports and exports.

Layout (``Storage`` builds every path; no other module joins a path to the root)::

    <root>/datasets/<name>/[cultivar=<c>/trip=<t>/]<key>.parquet    Hive-partitioned Parquet
    <root>/models/<name>/<version>/ + <root>/models/<name>/LATEST    versioned artefacts
    <root>/reports/<trip>/                                            HTML, summary.json, CSV
    <root>/exports/<trip>/                                            Foxglove MCAP, PLY

The root is a local path or a URL: a ``file:`` URL of this host (`_file_url_path`), anything
``pyarrow.fs.FileSystem.from_uri`` knows (``s3://``, ``gs://``, ``hdfs://``), else any fsspec URL
(``memory://``, within one process only: `check_persistent`, ...); the same code runs
against both. On object stores a rename is a copy then a delete: each file still appears whole or
not at all.

Datasets: every source (a recording, an image) is written as one Parquet file named by its key
(the sha256 of the source's bytes). A write goes to a hidden temporary file beside its
destination and is renamed into place only when complete, so a crash leaves the previous state;
writing the same key again replaces the file (and removes that key from any other partition), so
re-ingesting gives the same rows, never duplicates. Readers (pyarrow, DuckDB, Polars, Spark) skip
the hidden ``.*.tmp`` files and read the tree as is. Each write is checked against the dataset's
schema (`peduncle.schema`).

Partition values read as strings everywhere. Left to themselves, DuckDB and Polars take a trip
named by its date (``trip=2026-03-02``) for a DATE (and ``42`` for a number): in Polars
``pl.col("trip") == "2026-03-02"`` then raises. Two things keep them strings, each needed by one
reader with its usual call (``read_parquet('<dataset>/**/*.parquet', hive_partitioning=true)``,
``pl.scan_parquet(..., hive_partitioning=True)``):

- the partition columns are also stored in each part, as strings, after the other columns
  (`DatasetSchema.part_schema`): Polars takes a column's type from the file when the file has
  it (DuckDB does not: its Hive columns override the file's);
- a partition value DuckDB would cast (one starting with a digit, or ``epoch``, ``inf``,
  ``infinity``) has its first character percent-encoded in the path, ``trip=%32026-03-02``
  (`partition_segment`): DuckDB infers the type before decoding, so it reads VARCHAR, and every
  Hive reader decodes the value back to ``2026-03-02`` (Polars decodes first, hence the column).

`read` gives the partition columns as strings from the path (for every part alike). A part
written before this (partition columns in the path only, unencoded directories) still reads:
`read` takes them from its path, and the next write of its key moves it to the new directory.
The datasets' schema versions did not change (same columns, same types). pyarrow's and pandas's
own discovery (``pq.read_table(<dataset>)``, ``pd.read_parquet``) infer dictionary partition
columns that clash with the stored strings: give them the partitioning,
``partitioning=ds.HivePartitioning(pa.schema([("trip", pa.string()), ...]))``, or use `read`.

Other files (`atomic_write`): written under a hidden temporary name beside the target and renamed
into place when complete (on URL roots: spooled locally, uploaded, then moved).

Crashes and concurrent writers (local roots): a dataset's commits (rename into place, removing
the key elsewhere) run under an exclusive ``fcntl.flock`` on ``<root>/datasets/.locks/<name>.lock``
(models: ``<root>/models/.locks/<name>.lock``), so two runs on the same root never interleave
them. Each writer also holds a lock on its own temporary file while it writes; the next write
deletes the temporary files whose lock is free (their writer died: SIGKILL, power loss). On URL
roots temporary files older than a day are deleted instead. A damaged part on disk is reported by
``read`` as a ``DatasetError`` naming the file.

Concurrent writers (S3 roots, ``s3://``): an object store has no ``flock``, so the same lock is an
object, ``<root>/<area>/.locks/<name>.lock``, holding its owner (host, pid, a token) and an
expiry. It is created with a conditional put (``If-None-Match: *``: exactly one writer creates
it), renewed by its holder every third of `LOCK_TTL_S` (``If-Match`` its own ETag), and deleted on
release (``If-Match`` again, so a holder never deletes a lock that was taken from it). A writer
that finds the lock held waits (up to `LOCK_WAIT_S`, then `LockError` naming the holder); a lock
whose owner died (its pid is gone on this host, or it was not renewed before its expiry) is taken
over by a put ``If-Match`` the stale lock's ETag, so of two writers taking it over one wins. So
any number of processes on any number of machines may write one S3 root at once: their commits to
one dataset (and saves of one model) take turns, as on a local root. Clocks must agree to well
within `LOCK_TTL_S`. Other URL roots (``memory://``, ``gs://``, ...) serialise the commits of one
process only: run one writing process per root there.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import parse_qs, unquote, urlsplit

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from .config import storage_root
from .schema import DatasetSchema, load_schema

DATASETS, MODELS, REPORTS, EXPORTS = "datasets", "models", "reports", "exports"
_SAFE_VALUE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # fullmatch: no "/", no "\n", no ".."
_MAX_VALUE_CHARS = 128
_KEY = re.compile(r"[0-9a-f]{16,64}")
# letter-led values DuckDB's Hive reader casts to a DATE (case-insensitively): `partition_segment`
_DUCKDB_DATE_WORDS = frozenset({"epoch", "inf", "infinity"})
_TMP_SUFFIX = ".tmp"
_STALE_TMP_S = 24 * 3600  # URL roots (no locks): temporary files this old are orphans
_FRESH_TMP_S = 2.0  # a live writer locks its new temporary file within microseconds
_TEMP_PID = re.compile(r"\.(\d+)-[0-9a-f]{8}\.tmp$")  # the writer's pid in a `temp_name`
_SPOOL_BYTES = 64 << 20  # URL roots: a file being written stays in memory up to this size
LOCKS_DIR = ".locks"
LOCK_TTL_S = 60.0  # S3 roots: a lock not renewed for this long is stale (its owner died)
LOCK_WAIT_S = 600.0  # how long a writer waits for another's lock before `LockError`
_LOCK_POLL_S = (0.02, 0.5)  # first and longest pause between looks at a held lock
# PNG/JPEG bytes do not compress: store them plain and spend zstd only on the small columns
_BINARY_COMPRESSION = "none"
_OTHER_COMPRESSION = "zstd"


# how to repair a damaged part, where "re-run the step that wrote it" is not the whole story
_REPAIR = {
    # build restores each recording's split from the rows built from it (`build.update_splits`):
    # a fresh draw could put a held-out recording in train
    "splits": (
        "delete it and re-run build: each recording's split comes back from the split its "
        "rois, points and detections carry (one never built is assigned afresh)"
    ),
}
_REPAIR_DEFAULT = "delete it and re-run the step that wrote it"


class DatasetError(ValueError):
    """A dataset on disk cannot be read (a damaged or foreign part); the message names it."""


class LockError(RuntimeError):
    """A dataset's or model's lock stayed held by another writer (the message names the lock
    and its holder), or was taken from this writer while it held it."""


# --------------------------------------------------------------------------- file systems


def resolve_filesystem(root: str) -> tuple[pafs.FileSystem, str]:
    """(filesystem, base path) for a local path or a URL."""
    if root[:5].lower() == "file:":
        return pafs.LocalFileSystem(), _file_url_path(root)
    if "://" not in root:
        return pafs.LocalFileSystem(), os.path.abspath(root)
    try:
        return pafs.FileSystem.from_uri(root)
    except (pa.ArrowInvalid, ValueError, OSError):
        pass
    import fsspec  # only for URLs pyarrow does not know

    fs, path = fsspec.core.url_to_fs(root)
    return pafs.PyFileSystem(pafs.FSSpecHandler(fs)), path


def _file_url_path(root: str) -> str:
    """The local folder a ``file:`` URL names (RFC 8089): ``file:///x``, ``file://localhost/x``
    and the minimal ``file:/x`` are ``/x``; ValueError for what would name another folder than
    the one written (sweep 11: ``file://localhost/x`` and ``file:/x`` went under the working
    directory, ``%2F`` made two roots one folder)."""
    if "#" in root or "?" in root:
        # dropped by the URL parser: `file:///x/a#b` and `file:///x/a#c` were one root, named as two
        raise ValueError(
            f"storage root {root}: a file:// URL with a query or fragment ('?', '#') names the "
            "folder before it; write '#' as %23 and '?' as %3F, or give the path"
        )
    rest = root[5:]
    host, path = "", rest
    if rest.startswith("//"):
        host, slash, path = rest[2:].partition("/")
        path = slash + path
    if host.lower() not in ("", "localhost"):
        raise ValueError(
            f"storage root {root}: a file URL on another host ({host}) is no local folder; "
            "mount it and give the local path"
        )
    if not path.startswith("/"):
        raise ValueError(
            f"storage root {root}: a file URL names an absolute path (file:///x, "
            "file://localhost/x or file:/x); give a relative folder as a plain path"
        )
    if "%2f" in path.lower() or "%00" in path:
        # decoded, `u%2Ffive` is the folder u/five: another root's
        raise ValueError(
            f"storage root {root}: an encoded '/' (%2F) or NUL in a file URL's path names "
            "another folder than the one written; give the path"
        )
    # a literal space or non-ASCII character is the folder so named, as its %-encoding is
    return os.path.normpath(unquote(path))


def check_persistent(storage: Storage) -> Storage:
    """`storage`, or ValueError when its root keeps nothing past this process (``memory://``):
    a command's datasets, models and reports would vanish when it exits (sweep 11)."""
    handler = getattr(storage.fs, "handler", None)
    protocol = getattr(getattr(handler, "fs", None), "protocol", ())
    if "memory" in ((protocol,) if isinstance(protocol, str) else tuple(protocol)):
        raise ValueError(
            f"storage root {storage.root}: an in-memory filesystem keeps nothing after the "
            "command exits; give a folder or an object store (s3://...)"
        )
    return storage


def check_partition_value(name: str, value: Any) -> str:
    """`value` as a partition directory's value; ValueError unless it is a safe name (so no
    value, from a recording's metadata or anywhere, can point outside its dataset)."""
    value = "" if value is None else str(value)
    if not _SAFE_VALUE.fullmatch(value) or ".." in value or len(value) > _MAX_VALUE_CHARS:
        raise ValueError(
            f"{name} {value!r} cannot be a partition value: use letters, digits, "
            f"'.', '_' or '-' (start with a letter or digit, no '..', at most "
            f"{_MAX_VALUE_CHARS} characters)"
        )
    return value


def partition_segment(name: str, value: Any) -> str:
    """The directory ``name=value`` of one partition value (checked: `check_partition_value`).

    A value DuckDB's Hive reader would take for a date or a number (one starting with a digit,
    such as ``2026-03-02`` or ``42``, or one of its date words ``epoch``, ``inf``,
    ``infinity``) has its first character percent-encoded: ``trip=%32026-03-02``. DuckDB infers
    a partition's type before it decodes the value, so it reads a string; it, Polars, pyarrow
    and Spark decode it back to ``2026-03-02``.
    """
    value = check_partition_value(name, value)
    if value[0].isdigit() or value.lower() in _DUCKDB_DATE_WORDS:
        value = f"%{ord(value[0]):02X}{value[1:]}"
    return f"{name}={value}"


@contextmanager
def atomic_file(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Write one local file (a report, an export) under a hidden temporary name beside it,
    renamed into place when the block succeeds. The writer holds an ``flock`` on its temporary
    file while it writes; first, the directory's temporary files whose writer died are deleted
    (`sweep_files`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_files(path.parent)
    tmp = path.with_name(temp_name(path.name))
    fh = os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644), "wb")
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)  # waits while a sweep looks at it
        yield fh
        fh.flush()
        os.replace(tmp, path)
    finally:
        fh.close()  # releases the lock
        tmp.unlink(missing_ok=True)


def temp_name(name: str) -> str:
    """The hidden temporary name `atomic_file` writes `name` under: with the writer's process
    id, so that a sweep knows a dead writer's file however young it is."""
    return f".{name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{_TMP_SUFFIX}"


def _writer_is_dead(filename: str) -> bool:
    """Whether the process named in a `temp_name` has exited (False when unsure)."""
    m = _TEMP_PID.search(filename)
    if m is None or int(m.group(1)) == os.getpid():
        return False
    try:
        os.kill(int(m.group(1)), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def sweep_files(directory: str | os.PathLike[str]) -> int:
    """Delete the orphaned ``.*.tmp`` files of a local directory: those no writer holds a lock
    on and either not just created or left by a process that has exited (their writer died:
    SIGKILL, power loss); returns how many. A young file of a live process is kept: its writer
    may not have locked it yet. Without the dead writer's check, a rerun right after a crash
    kept the crash's file."""
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return 0
    return sum(
        remove_abandoned(e.path, os.unlink, 0.0 if _writer_is_dead(e.name) else _FRESH_TMP_S)
        for e in entries
        if e.name.startswith(".") and e.name.endswith(_TMP_SUFFIX)
    )


def remove_abandoned(path: str, remove: Callable[[str], object], min_age_s: float = 0.0) -> bool:
    """Remove a writer's temporary file or folder unless a live writer holds its flock (or it
    is younger than `min_age_s`: its writer may not have locked it yet); True when removed."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False  # gone already, or a link
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        if time.time() - os.fstat(fd).st_mtime < min_age_s:
            return False
        remove(path)
        return True
    except OSError:
        return False  # a live writer holds it
    finally:
        os.close(fd)


# ---- lock objects (S3 roots): helpers of `Storage.lock`

_PROCESS_LOCKS: dict[str, threading.Lock] = {}
_PROCESS_LOCKS_GUARD = threading.Lock()


def _process_lock(location: str) -> threading.Lock:
    """This process's lock of one lock location (URL roots), shared by its `Storage`s."""
    with _PROCESS_LOCKS_GUARD:
        return _PROCESS_LOCKS.setdefault(location, threading.Lock())


def _pid_namespace() -> str:
    """Which pid numbering this process's pid belongs to (containers sharing a host name
    number their processes apart); "" where unknown."""
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return ""


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds")


def _bucket_key(path: str) -> dict[str, str]:
    bucket, _, key = path.lstrip("/").partition("/")
    return {"Bucket": bucket, "Key": key}


def _put(s3: Any, path: str, body: bytes, **condition: str) -> str:
    """A conditional put (``IfNoneMatch="*"`` / ``IfMatch=etag``); returns the new ETag."""
    return s3.call_s3("put_object", **_bucket_key(path), Body=body, **condition)["ETag"]


def _refused(exc: BaseException) -> bool:
    """Whether an S3 request failed on its condition (another writer's lock is there, or it
    changed or went since it was read) rather than on the store."""
    if isinstance(exc, (FileExistsError, FileNotFoundError)):
        return True
    cause = exc.__cause__
    response = getattr(cause, "response", None) or {}
    code = str(response.get("Error", {}).get("Code", ""))
    # 409 ConditionalRequestConflict: a concurrent conditional write of the same key on AWS
    return code in {"PreconditionFailed", "412", "ConditionalRequestConflict", "409", "NoSuchKey"}


def _stale(held: dict | None) -> bool:
    """Whether a lock's owner is gone: its expiry passed without a renewal, or it was a
    process of this host (and pid namespace) that has exited; an unreadable record is stale."""
    try:
        expires, pid = float(held["expires"]), int(held["pid"])
    except (TypeError, KeyError, ValueError):
        return True
    if time.time() > expires:
        return True
    if held.get("host") == socket.gethostname() and held.get("pid_namespace") == _pid_namespace():
        if pid == os.getpid():
            return False  # ours, left by a release that failed: it expires
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except OSError:
            return False  # alive, another user's
    return False


def _describe(held: dict | None) -> str:
    if not held:
        return "an unreadable lock record"
    expires = held.get("expires")
    until = _iso(float(expires)) if isinstance(expires, int | float) else "?"
    return (
        f"pid {held.get('pid', '?')} on {held.get('host', '?')}, last renewed "
        f"{held.get('renewed', '?')}, expires {until}"
    )


def partition_filter(cultivar: str | None, trip: str | None):
    """A pyarrow filter on the cultivar and trip partition columns (None: any)."""
    expr = None
    for col, val in (("cultivar", cultivar), ("trip", trip)):
        if val is not None:
            e = pc.field(col) == val
            expr = e if expr is None else expr & e
    return expr


def _layout_problem(schema: DatasetSchema, physical: pa.Schema) -> str | None:
    """Why a part's columns (from its footer) do not fit the dataset's schema, or None. A
    column a later schema version added (nullable) may be absent and reads as nulls; so may a
    partition column of a part written before they were stored in the files (read from the
    path)."""
    have = {f.name: f.type for f in physical}
    for f in schema.part_schema:
        if f.name not in have:
            if not (f.nullable or f.name in schema.partitioning):
                return f"it has no column {f.name}"
        elif not have[f.name].equals(f.type):
            return f"its column {f.name} is {have[f.name]}, not {f.type}"
    extra = sorted(set(have) - set(schema.part_schema.names))
    return f"it has columns the schema does not: {', '.join(extra)}" if extra else None


def _moved_by_hand(
    schema: DatasetSchema, fragment: ds.ParquetFileFragment, base: str
) -> str | None:
    """Whether a part lies in another partition folder than the one its stored partition columns
    name (the footer's statistics; a part written before they were stored has none to compare):
    readers disagree then (pyarrow and DuckDB take the folder, Polars the column)."""
    folders = fragment.path[len(base) :].strip("/").split("/")[:-1]
    metadata = fragment.metadata
    columns = [metadata.schema.column(i).path for i in range(metadata.num_columns)]
    for folder in folders:
        col, _, segment = folder.partition("=")
        if col not in schema.partitioning or col not in columns:
            continue
        want = unquote(segment)
        for g in range(metadata.num_row_groups):
            stats = metadata.row_group(g).column(columns.index(col)).statistics
            if stats is not None and stats.has_min_max and (stats.min, stats.max) != (want, want):
                return f"lies under {col}={want} but its rows say {col}={stats.min}"
    return None


def check_name(what: str, value: str) -> str:
    """`value` as one path segment under the root (a model name, a version, a file name):
    ValueError for anything that could lead elsewhere or hide as a temporary file."""
    if (
        not value
        or not isinstance(value, str)
        or any(c in value for c in "/\\\0\n")
        or value.startswith(".")
        or len(value) > 255
    ):
        raise ValueError(f"bad {what} {value!r}")
    return value


class Storage:
    """One storage root (a path or URL; default: --storage, $PEDUNCLE_STORAGE, storage/) and its
    layout: every path under the root comes from here."""

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = storage_root(None if root is None else str(root))
        self.fs, self.base = resolve_filesystem(self.root)
        self.local = isinstance(self.fs, pafs.LocalFileSystem)
        if self.local and os.path.exists(self.base) and not os.path.isdir(self.base):
            raise ValueError(f"storage root {self.root} is a file, not a folder")
        self._swept: set[str] = set()  # datasets whose every partition was swept of orphans
        self.lock_ttl_s, self.lock_wait_s = LOCK_TTL_S, LOCK_WAIT_S
        self._s3: Any = None  # S3 roots: the s3fs client of the lock objects (made on first use)

    def __repr__(self) -> str:
        return f"Storage({self.root!r})"

    # ---- the layout

    def path(self, *parts: str) -> str:
        """A path under the root, in the root's filesystem (each part checked: `check_name`)."""
        return "/".join([self.base.rstrip("/"), *(check_name("path part", p) for p in parts)])

    def location(self, path: str) -> str:
        """`path` as the user names it: a local path, or the URL of an object."""
        if self.local:
            return path
        return f"{self.scheme}://{path.lstrip('/')}"

    @property
    def scheme(self) -> str:
        return self.root.split("://", 1)[0] if "://" in self.root else "file"

    def fs_path(self, path: str) -> str:
        """A path in the root's filesystem from itself or from its `location` (a URL), so the
        paths this class hands out as locations (reports, model folders) come back in."""
        prefix = f"{self.scheme}://"
        if self.local or not path.startswith(prefix):
            return path
        rest = path[len(prefix) :]
        return "/" + rest if self.base.startswith("/") else rest

    def dataset_path(self, name: str) -> str:
        return self.path(DATASETS, name)

    def models_path(self, *parts: str) -> str:
        """``models/[<name>/[<version>/[<file>]]]``."""
        return self.path(MODELS, *parts)

    def report_path(self, trip: str, *parts: str) -> str:
        """``reports/<trip>/[<file>]``."""
        return self.path(REPORTS, check_partition_value("trip", trip), *parts)

    def export_path(self, trip: str, *parts: str) -> str:
        """``exports/<trip>/[<file or folder>/...]``."""
        return self.path(EXPORTS, check_partition_value("trip", trip), *parts)

    def partition_path(self, name: str, partition: dict[str, Any]) -> str:
        schema = load_schema(name)
        if set(partition) != set(schema.partitioning):
            raise ValueError(
                f"dataset {name} is partitioned by {list(schema.partitioning)}, "
                f"got {sorted(partition)}"
            )
        parts = [partition_segment(p, partition[p]) for p in schema.partitioning]
        path = "/".join([self.dataset_path(name), *parts])
        if self.local:  # belt and braces: the directory must lie inside the dataset
            inside = os.path.realpath(self.dataset_path(name))
            if os.path.commonpath([inside, os.path.realpath(path)]) != inside:
                raise ValueError(f"partition {partition} points outside {inside}")
        return path

    # ---- files other than dataset parts (model artefacts, reports, exports)

    @contextmanager
    def atomic_write(self, path: str) -> Iterator[BinaryIO]:
        """Write one file: it appears whole when the block succeeds; an exception leaves the
        previous file (or none). Local roots: a locked temporary file beside it, renamed into
        place (`atomic_file`); URL roots: spooled here, uploaded under a temporary name beside
        it, then moved into place."""
        path = self.fs_path(path)
        if self.local:
            with atomic_file(path) as fh:
                yield fh
            return
        directory, name = path.rsplit("/", 1)
        self.fs.create_dir(directory, recursive=True)
        self._sweep(directory)
        tmp = f"{directory}/.{name}.{uuid.uuid4().hex[:8]}{_TMP_SUFFIX}"
        with tempfile.SpooledTemporaryFile(max_size=_SPOOL_BYTES) as spool:
            yield spool
            spool.seek(0)
            try:
                with self.fs.open_output_stream(tmp) as out:
                    shutil.copyfileobj(spool, out)
                self.fs.move(tmp, path)
            finally:
                self._delete_quietly(tmp)

    def write_bytes(self, path: str, data: bytes) -> None:
        with self.atomic_write(path) as fh:
            fh.write(data)

    def read_bytes(self, path: str) -> bytes:
        with self.fs.open_input_stream(self.fs_path(path)) as fh:
            return fh.read()

    def is_file(self, path: str) -> bool:
        return self.fs.get_file_info(self.fs_path(path)).type == pafs.FileType.File

    def list_dir(self, path: str) -> list[pafs.FileInfo]:
        """The entries of one folder (none when it does not exist), sorted by name."""
        try:
            infos = self.fs.get_file_info(
                pafs.FileSelector(self.fs_path(path), allow_not_found=True)
            )
        except (FileNotFoundError, NotADirectoryError):
            return []
        return sorted(infos, key=lambda i: i.base_name)

    def delete_file(self, path: str) -> None:
        self._delete_quietly(self.fs_path(path))

    def delete_empty_folders(self, path: str) -> None:
        """Remove `path` and the folders below it that hold no file (on an object store there
        are no folders: nothing to do); a folder with a file stays, with its parents."""
        if not self.local:
            return
        below = [i.path for i in self.list_dir(path) if i.type == pafs.FileType.Directory]
        for folder in below:
            self.delete_empty_folders(folder)
        if not self.list_dir(path):
            with suppress(OSError):
                self.fs.delete_dir(self.fs_path(path))

    @contextmanager
    def local_folder(self, path: str) -> Iterator[Path]:
        """A folder of the root as a local folder, to read with libraries that want a path
        (torch, numpy): the folder itself on a local root, a temporary copy of it otherwise."""
        path = self.fs_path(path)
        if self.local:
            yield Path(path)
            return
        with tempfile.TemporaryDirectory(prefix="peduncle-") as tmp:
            for info in self.fs.get_file_info(pafs.FileSelector(path, recursive=True)):
                if info.type != pafs.FileType.File:
                    continue
                target = Path(tmp, info.path[len(path.rstrip("/")) + 1 :])
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(self.read_bytes(info.path))
            yield Path(tmp)

    # ---- locks and orphans

    def lock_path(self, area: str, name: str) -> str:
        return f"{self.path(area)}/{LOCKS_DIR}/{check_name('lock', name)}.lock"

    @contextmanager
    def lock(
        self, area: str, name: str, on_wait: Callable[[], object] | None = None
    ) -> Iterator[None]:
        """Exclusive lock of one dataset's or model's commits, ``<root>/<area>/.locks/<name>.lock``:
        an ``flock`` on local roots, a lock object on S3 roots (`_object_lock`), and on other URL
        roots a lock of this process only. Waits for another holder up to `lock_wait_s` (local
        roots: for as long as it is held), calling `on_wait` first (local roots)."""
        path = self.lock_path(area, name)
        if self.local:
            os.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    if on_wait is not None:
                        on_wait()
                    fcntl.flock(fd, fcntl.LOCK_EX)
                yield
            finally:
                os.close(fd)  # releases the lock
            return
        # threads of one process queue here, so only one of them polls the store
        mine = _process_lock(self.location(path))
        if not mine.acquire(timeout=self.lock_wait_s):
            raise LockError(
                f"{self.location(path)}: held by another thread of this process for over "
                f"{self.lock_wait_s:.0f} s"
            )
        try:
            if self._s3_client() is None:
                yield
            else:
                with self._object_lock(path, f"{area}/{name}"):
                    yield
        finally:
            mine.release()

    # ---- S3 lock objects (conditional puts)

    def _s3_client(self) -> Any:
        """The s3fs filesystem that makes the conditional requests of lock objects on an S3 root
        (configured as pyarrow is: AWS_ENDPOINT_URL, AWS_* credentials, the root URL's
        ``endpoint_override`` / ``region``); None on other roots."""
        if self._s3 is not None or self.local:
            return self._s3
        handler = getattr(self.fs, "handler", None)
        wrapped = getattr(handler, "fs", None)  # an fsspec filesystem in a PyFileSystem
        if wrapped is not None:
            protocols = (
                wrapped.protocol if isinstance(wrapped.protocol, tuple) else (wrapped.protocol,)
            )
            if "s3" in protocols:
                self._s3 = wrapped
            return self._s3
        if self.fs.type_name != "s3":
            return None
        try:
            import s3fs
        except ImportError as exc:
            raise LockError(
                f"{self.root}: the locks of an S3 root need s3fs (pip install 'peduncle[s3]')"
            ) from exc
        query = parse_qs(urlsplit(self.root).query)
        client: dict[str, Any] = {"region_name": getattr(self.fs, "region", None) or None}
        if "endpoint_override" in query:
            endpoint = query["endpoint_override"][0]
            scheme = query.get("scheme", ["https"])[0]
            client["endpoint_url"] = endpoint if "://" in endpoint else f"{scheme}://{endpoint}"
        if "region" in query:
            client["region_name"] = query["region"][0]
        keys = {}
        if "access_key" in query and "secret_key" in query:
            keys = {"key": query["access_key"][0], "secret": query["secret_key"][0]}
        self._s3 = s3fs.S3FileSystem(
            skip_instance_cache=True,
            client_kwargs={k: v for k, v in client.items() if v},
            **keys,
        )
        return self._s3

    def _lock_body(self, path: str, holds: str, token: str) -> bytes:
        now = time.time()
        return json.dumps(
            {
                "lock": self.location(path),
                "holds": holds,
                "token": token,
                "host": socket.gethostname(),
                "pid_namespace": _pid_namespace(),
                "pid": os.getpid(),
                "renewed": _iso(now),
                "expires": now + self.lock_ttl_s,
            }
        ).encode()

    @contextmanager
    def _object_lock(self, path: str, holds: str) -> Iterator[None]:
        """Hold the lock object `path` (see the module's docstring) while the block runs; a
        thread renews it every third of `lock_ttl_s`."""
        s3 = self._s3_client()
        token = uuid.uuid4().hex
        etag = self._acquire(s3, path, holds, token)
        state: dict[str, Any] = {"etag": etag, "lost": False, "by": None}
        stop = threading.Event()

        def renew() -> None:
            while not stop.wait(self.lock_ttl_s / 3):
                try:
                    state["etag"] = _put(
                        s3, path, self._lock_body(path, holds, token), IfMatch=state["etag"]
                    )
                except OSError as exc:
                    if _refused(exc):  # taken over (or deleted): we were thought dead
                        state["lost"] = True
                        try:
                            state["by"] = self._holder(s3, path)[0]
                        except OSError:
                            pass
                        return
                    # a network error: try again; the lock holds until its expiry

        renewer = threading.Thread(target=renew, name=f"lock {holds}", daemon=True)
        renewer.start()
        try:
            yield
        finally:
            stop.set()
            renewer.join()
            if not state["lost"]:
                try:
                    s3.call_s3("delete_object", **_bucket_key(path), IfMatch=state["etag"])
                except OSError:
                    pass  # gone or taken over; a lock left behind expires
        if state["lost"]:
            by = f"by {_describe(state['by'])}" if state["by"] is not None else "and deleted"
            raise LockError(
                f"{self.location(path)}: this writer's lock on {holds} was taken over while it "
                f"held it ({by}), as if it had not been renewed for {self.lock_ttl_s:.0f} s "
                "(was the process paused?); another writer may have committed meanwhile: rerun "
                "this step"
            )

    def _acquire(self, s3: Any, path: str, holds: str, token: str) -> str:
        """Create the lock object or take over a stale one; wait while a live writer holds it.
        Returns its ETag."""
        deadline = time.monotonic() + self.lock_wait_s
        pause = _LOCK_POLL_S[0]
        while True:
            try:
                return _put(s3, path, self._lock_body(path, holds, token), IfNoneMatch="*")
            except OSError as exc:
                if not _refused(exc):
                    raise
            held, etag = self._holder(s3, path)
            if etag is None:
                continue  # released meanwhile
            if _stale(held):
                try:  # replaces exactly the stale lock: of two writers taking it over, one wins
                    return _put(s3, path, self._lock_body(path, holds, token), IfMatch=etag)
                except OSError as exc:
                    if not _refused(exc):
                        raise
                continue
            if time.monotonic() > deadline:
                raise LockError(
                    f"{self.location(path)}: {holds} is locked by another writer "
                    f"({_describe(held)}); waited {self.lock_wait_s:.0f} s. Another run is "
                    f"committing to it on this root: rerun when it ends. A lock whose writer "
                    f"died is taken over once it expires ({self.lock_ttl_s:.0f} s after its last "
                    "renewal)"
                )
            time.sleep(pause)
            pause = min(pause * 2, _LOCK_POLL_S[1])

    @staticmethod
    def _holder(s3: Any, path: str) -> tuple[dict | None, str | None]:
        """(the lock object's owner record, its ETag); (None, None) when there is none. The ETag
        is read first: the record is then as new or newer, and a takeover `If-Match` that ETag
        fails if the lock changed in between."""
        try:
            etag = s3.call_s3("head_object", **_bucket_key(path))["ETag"]
            body = s3.cat_file(path)
        except FileNotFoundError:
            return None, None
        try:
            held = json.loads(body)
            return (held if isinstance(held, dict) else {}), etag
        except ValueError:
            return {}, etag  # not a lock's record: stale

    def _hold(self, tmp: str) -> int | None:
        """Create the temporary file `tmp` and lock it for as long as this writer lives."""
        if not self.local:
            return None
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return fd

    def _sweep(self, directory: str) -> int:
        """Delete the orphaned temporary files of one directory (their writer is gone)."""
        try:
            infos = self.fs.get_file_info(pafs.FileSelector(directory, allow_not_found=True))
        except OSError:
            return 0
        removed = 0
        for info in infos:
            if not (
                info.type == pafs.FileType.File
                and info.base_name.startswith(".")
                and info.base_name.endswith(_TMP_SUFFIX)
            ):
                continue
            if self.local:
                removed += remove_abandoned(info.path, os.unlink)
            elif info.mtime is not None and time.time() - info.mtime.timestamp() > _STALE_TMP_S:
                self._delete_quietly(info.path)
                removed += 1
        return removed

    def _setup_lock(self, name: str) -> AbstractContextManager[None]:
        """The lock around sweeping and creating a temporary file: the dataset's on local roots
        (a sweep must not take a file its writer has not locked yet), none on URL roots (the
        sweep deletes day-old files only), where then only commits take the lock object."""
        return self.lock(DATASETS, name) if self.local else nullcontext()

    def sweep(self, name: str) -> int:
        """Delete the orphaned temporary files of every partition of a dataset."""
        with self._setup_lock(name):
            removed = sum(self._sweep(d) for d in self._partition_dirs(name))
        self._swept.add(name)
        return removed

    # ---- writing

    @contextmanager
    def writer(self, name: str, key: str, **partition: Any) -> Iterator[PartWriter]:
        """Write one keyed part; it replaces that key's part when the block succeeds.

        An exception inside the block (or a part with no rows) leaves the dataset as it was; an
        empty successful part deletes the key (nothing left to say about that source).
        """
        if not _KEY.fullmatch(key):
            raise ValueError(f"bad part key {key!r} (want 16-64 lowercase hex digits)")
        schema = load_schema(name)
        directory = self.partition_path(name, partition)
        values = {p: check_partition_value(p, partition[p]) for p in schema.partitioning}
        final = f"{directory}/{key}.parquet"
        tmp = f"{directory}/.{key}.{uuid.uuid4().hex[:8]}{_TMP_SUFFIX}"
        if name not in self._swept:
            self.sweep(name)
        with self._setup_lock(name):
            self.fs.create_dir(directory, recursive=True)
            self._sweep(directory)
            held = self._hold(tmp)
        part = PartWriter(schema, self.fs, tmp, values)
        try:
            yield part
            part.close()
            with self.lock(DATASETS, name):
                if part.rows:
                    self.fs.move(tmp, final)
                    self._drop_key(name, key, keep=final)
                else:
                    self._delete_quietly(tmp)
                    self._drop_key(name, key, keep=None)
        finally:
            part.abort()
            self._delete_quietly(tmp)
            if held is not None:
                os.close(held)

    def replace(self, name: str, key: str, rows: list[dict[str, Any]], **partition: Any) -> int:
        """Replace the part `key` with `rows` (none: delete it); returns the rows written."""
        with self.writer(name, key, **partition) as w:
            if rows:
                w.write_rows(rows)
        return len(rows)

    def delete_key(self, name: str, key: str) -> int:
        with self.lock(DATASETS, name):
            return self._drop_key(name, key, keep=None)

    def _delete_quietly(self, path: str) -> None:
        try:
            if self.fs.get_file_info(path).type != pafs.FileType.NotFound:
                self.fs.delete_file(path)
        except OSError:
            pass

    def part_files(self, name: str) -> list[str]:
        """Every part of a dataset (DatasetError for a file there that is none: it would be
        read as data by a reader of the folder)."""
        base = self.dataset_path(name)
        if self.fs.get_file_info(base).type == pafs.FileType.NotFound:
            return []
        sel = pafs.FileSelector(base, recursive=True)
        files = sorted(
            f.path
            for f in self.fs.get_file_info(sel)
            if f.type == pafs.FileType.File
            and f.base_name.endswith(".parquet")
            and not f.base_name.startswith((".", "_"))
        )
        depth = len(load_schema(name).partitioning)
        for path in files:  # a copy or a foreign file would be read as data (rows twice)
            *dirs, file = path[len(base) :].strip("/").split("/")
            if not _KEY.fullmatch(file[: -len(".parquet")]) or len(dirs) != depth:
                raise DatasetError(
                    f"dataset {name}: {self.location(path)} is not one of its parts (a part is "
                    f"<key>.parquet, 16-64 lowercase hex digits, {depth} partition folder(s) "
                    "down) and would be read as data: move it out of "
                    f"{self.location(self.dataset_path(name))}"
                )
        return files

    def _partition_dirs(self, name: str) -> list[str]:
        """Every partition directory of a dataset (the dataset's own for an unpartitioned one)."""
        dirs = [self.dataset_path(name)]
        for _ in load_schema(name).partitioning:
            found = []
            for d in dirs:
                try:
                    infos = self.fs.get_file_info(pafs.FileSelector(d, allow_not_found=True))
                except (FileNotFoundError, OSError):
                    continue
                found += [
                    i.path
                    for i in infos
                    if i.type == pafs.FileType.Directory and "=" in i.base_name
                ]
            dirs = found
        return dirs

    def _drop_key(self, name: str, key: str, keep: str | None) -> int:
        """Delete the key's part wherever it is (but `keep`): one look per partition."""
        candidates = [f"{d}/{key}.parquet" for d in self._partition_dirs(name)]
        dropped = 0
        for info in self.fs.get_file_info(candidates) if candidates else []:
            if info.type == pafs.FileType.File and info.path != keep:
                self.fs.delete_file(info.path)
                dropped += 1
        return dropped

    # ---- reading

    def keys(self, name: str) -> list[str]:
        return sorted({p.rsplit("/", 1)[-1][: -len(".parquet")] for p in self.part_files(name)})

    def dataset(self, name: str, files: list[str] | None = None) -> ds.Dataset:
        """The dataset over its parts (or over `files`, some of them)."""
        schema = load_schema(name)
        files = self.part_files(name) if files is None else files
        part = (  # strings, percent-decoded ("uri": `partition_segment`)
            ds.HivePartitioning(
                pa.schema([pa.field(p, pa.string()) for p in schema.partitioning]),
                segment_encoding="uri",
            )
            if schema.partitioning
            else None
        )
        full = schema.full_schema
        return ds.dataset(
            files,
            schema=full,
            format=ds.ParquetFileFormat(
                default_fragment_scan_options=ds.ParquetFragmentScanOptions(
                    page_checksum_verification=True
                )
            ),
            filesystem=self.fs,
            partitioning=part,
            partition_base_dir=self.dataset_path(name),
        )

    def read(
        self,
        name: str,
        columns: list[str] | None = None,
        filter: Any = None,  # noqa: A002 - pyarrow's own name
        files: list[str] | None = None,
    ) -> pa.Table:
        """The whole dataset (partition columns included), optionally a column subset/filter
        (or only its parts `files`: `read_key`).

        Raises DatasetError naming the file when a part is damaged or does not hold the
        dataset's schema (a part lacking a required column would otherwise read as nulls). A part
        written before a schema version added a nullable column reads that column as nulls; one
        written before the partition columns were stored in the files takes them from its path.
        """
        schema = load_schema(name)
        try:
            dataset = self.dataset(name, files)
            # footers only (a foreign part is refused), of the partitions `filter` can select
            for fragment in dataset.get_fragments(filter=filter):
                if _layout_problem(schema, fragment.physical_schema):
                    self.check_part(name, fragment.path)
                if moved := _moved_by_hand(schema, fragment, self.dataset_path(name)):
                    raise DatasetError(
                        f"dataset {name}: {self.location(fragment.path)} {moved}: was it moved by "
                        "hand? Its rows would change partition; put it back, or remove it and "
                        "write it again (ingest, build, detect)"
                    )
            table = dataset.to_table(columns=columns, filter=filter)
        except (pa.ArrowException, OSError) as exc:
            raise self.diagnose(name, exc) from exc
        required = {n for n, _, nullable in load_schema(name).columns if not nullable}
        if any(table.column(c).null_count for c in table.column_names if c in required):
            raise self.diagnose(name, None)
        return table

    def read_key(self, name: str, key: str, columns: list[str] | None = None) -> pa.Table:
        """The rows of one part (`read` of that file alone: a step working part by part would
        otherwise open every part's footer for each, quadratic in the parts)."""
        return self.read(name, columns, files=self.key_files(name, key))

    def key_files(self, name: str, key: str) -> list[str]:
        """The file of part `key` (none when it is not stored; two only after a crash between
        writing it into a new partition and removing it from the old one)."""
        candidates = [f"{d}/{key}.parquet" for d in self._partition_dirs(name)]
        infos = self.fs.get_file_info(candidates) if candidates else []
        return [i.path for i in infos if i.type == pafs.FileType.File]

    def read_readable(self, name: str, columns: list[str]) -> tuple[pa.Table, list[str]]:
        """`read`, passing over the parts that do not read (each checked whole: slower): the
        rows of the others, and the damaged parts' paths. For a step that rewrites them."""
        try:
            return self.read(name, columns), []
        except DatasetError:
            pass
        good, bad = [], []
        for path in self.part_files(name):
            try:
                self.check_part(name, path)
                good.append(path)
            except DatasetError:
                bad.append(self.location(path))
        return self.dataset(name, good).to_table(columns=columns), bad

    def check_part(self, name: str, path: str) -> None:
        """Read one part whole and check it against the schema; DatasetError when it fails."""
        schema = load_schema(name)
        expected = schema.part_schema
        try:
            with self.fs.open_input_file(path) as fh:
                table = pq.ParquetFile(fh, page_checksum_verification=True).read()
        except (pa.ArrowException, OSError) as exc:
            raise DatasetError(
                f"dataset {name}: {path} is damaged (not a readable Parquet file: {exc}); "
                + _REPAIR.get(name, _REPAIR_DEFAULT)
            ) from exc
        problem = _layout_problem(schema, table.schema) or next(
            (
                f"its column {f.name} has nulls"
                for f in expected
                if not f.nullable
                and f.name in table.column_names
                and table.column(f.name).null_count
            ),
            None,
        )
        if problem:
            raise DatasetError(
                f"dataset {name}: {path} does not hold the dataset's schema ({problem}); "
                + _REPAIR.get(name, _REPAIR_DEFAULT)
            )

    def diagnose(self, name: str, exc: Exception | None) -> DatasetError:
        """The DatasetError naming the first part of `name` that does not read (or `exc`)."""
        for path in self.part_files(name):
            try:
                self.check_part(name, path)
            except DatasetError as found:
                return found
        return DatasetError(f"dataset {name} under {self.dataset_path(name)}: unreadable: {exc}")


class PartWriter:
    """Streams checked record batches into one temporary Parquet file: the rows' columns, then
    the part's `partition` values as columns (`DatasetSchema.part_schema`)."""

    def __init__(
        self,
        schema: DatasetSchema,
        fs: pafs.FileSystem,
        path: str,
        partition: dict[str, str] | None = None,
    ) -> None:
        self.schema = schema
        self.fs, self.path = fs, path
        self.partition = partition or {}
        self.rows = 0
        self._writer: pq.ParquetWriter | None = None
        self._stream = None

    def _open(self) -> pq.ParquetWriter:
        if self._writer is None:
            fschema = self.schema.part_schema
            compression = {
                f.name: (_BINARY_COMPRESSION if pa.types.is_binary(f.type) else _OTHER_COMPRESSION)
                for f in fschema
            }
            self._stream = self.fs.open_output_stream(self.path)
            self._writer = pq.ParquetWriter(
                self._stream,
                fschema,
                compression=compression,
                write_statistics=True,
                write_page_checksum=True,  # a flipped byte in a page is found on read
                # no dictionary pages for the image blobs (every value is unique, and a
                # dictionary page's checksum is not verified on read)
                use_dictionary=[f.name for f in fschema if not pa.types.is_binary(f.type)],
            )
        return self._writer

    def write_rows(self, rows: Iterable[dict[str, Any]]) -> None:
        rows = list(rows)
        if rows:
            self.write_table(self.schema.table(rows))

    def write_table(self, table: pa.Table) -> None:
        """Write a table of the dataset's `file_schema` (checked), with the partition columns."""
        self.schema.check(table)
        if table.num_rows:
            self._open().write_table(self._with_partition(table))
            self.rows += table.num_rows

    def _with_partition(self, table: pa.Table) -> pa.Table:
        fields = self.schema.part_schema
        for p in self.schema.partitioning:
            values = pa.array([self.partition[p]] * table.num_rows, fields.field(p).type)
            table = table.append_column(fields.field(p), values)
        return table

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._stream.close()
            self._writer = self._stream = None

    def abort(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - aborting: the temporary file is deleted anyway
            self._writer = self._stream = None
