"""The one check every damaged input goes through."""

from __future__ import annotations

import hashlib
import re
import traceback
from pathlib import Path

import cv2
import numpy as np
import pyarrow.compute as pc
import pytest

from peduncle.hashing import file_sha256
from peduncle.ingest.recordings import IngestOptions, ingest_recording
from peduncle.recording.reader import RecordingError
from peduncle.storage import Storage
from tests.recording import factory as F

from .counts import COUNTS, record


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under a storage root (lock files aside)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(Path(root).rglob("*"))
        if p.is_file() and ".locks" not in p.parts
    }


def leftovers(root: Path) -> list[str]:
    """Temporary or partial files left anywhere under a storage root."""
    return [
        str(p)
        for p in Path(root).rglob("*")
        if p.name.endswith(".tmp")
        or p.name.startswith(".")
        and p.is_file()
        and ".locks" not in p.parts
    ]


def _png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def rows_for(storage: Storage, name: str, sha: str) -> list[dict]:
    t = storage.read(name)
    return t.filter(pc.field("recording_sha256") == sha).to_pylist()


def check_ingest(
    kind: str,
    path: Path,
    frames: list[F.Frame],
    fresh,
    *,
    expect: str,  # error | skip | damage | clean | damage-or-error
    match: str | None = None,
    level: str | None = None,
    n_frames: int | None = None,
    opts: IngestOptions | None = None,
    depth_fix=None,  # expected depth from the source frame's, where ingest changes pixels
    strict: bool = True,
) -> dict:
    """Ingest `path` into a copy of the previous storage and check everything the issue asks."""
    opts = opts or IngestOptions()
    store = fresh("s")
    before = snapshot(store)
    storage = Storage(str(store))
    outcome, err, summary = None, "", None
    try:
        summary = ingest_recording(path, storage, opts)
        outcome = "ok"
    except RecordingError as exc:
        outcome, err = "error", str(exc)
    except Exception as exc:  # noqa: BLE001 - a crash: counted, then the test fails
        COUNTS["crashes"].append(f"{kind}: {path.name}: {traceback.format_exc(limit=3)}")
        record(kind, outcome="crash")
        raise AssertionError(f"{kind}: crash: {type(exc).__name__}: {exc}") from exc
    record(kind, outcome=outcome)
    after = snapshot(store)
    for name, digest in before.items():
        assert after.get(name) == digest, f"{kind}: previous dataset file {name} changed"
    assert not leftovers(store), f"{kind}: partial files left: {leftovers(store)}"
    sha = file_sha256(path)
    rows = rows_for(storage, "frames", sha)
    errs = rows_for(storage, "ingest_errors", sha)
    by_stamp = {f.stamp_ns: f for f in frames}
    for r in rows:  # whatever was written is right
        f = by_stamp[r["stamp_ns"]]
        assert r["depth_stamp_ns"] == f.depth_stamp_ns, kind
        assert np.array_equal(_png(r["colour"]), F.expected_colour(f.colour, "rgb8")), kind
        want = depth_fix(f.depth_mm) if depth_fix else f.depth_mm
        assert np.array_equal(_png(r["depth"]), want), kind
    assert len({r["stamp_ns"] for r in rows}) == len(rows), f"{kind}: duplicate rows"
    # nothing lost silently: fewer rows than the source's frames needs an error or a row
    explained = outcome == "error" or bool(errs)
    lost = len(rows) < len(frames) and not explained
    if n_frames is not None and outcome == "ok" and len(rows) != n_frames:
        lost = True
    if lost:
        COUNTS["silent_loss"].append(f"{kind}: {path.name}: {len(rows)} of {len(frames)} rows")
    assert not lost, f"{kind}: {len(rows)} rows of {len(frames)}, n_frames={n_frames}, {errs}"

    if expect == "error":
        assert outcome == "error", f"{kind}: expected an error, got {summary}"
    elif expect in ("skip", "clean", "damage"):
        assert outcome == "ok", f"{kind}: expected ok, got error {err}"
    if outcome == "error":
        assert str(path) in err, f"{kind}: the error does not name the file: {err}"
        assert not rows
        assert any(e["level"] == "recording" and str(path) in e["reason"] for e in errs), errs
    if match:
        text = err + " | " + " | ".join(e["reason"] for e in errs)
        assert re.search(match, text), f"{kind}: {match!r} not in {text!r}"
    if expect == "skip":
        hits = [e for e in errs if e["level"] == (level or "frame")]
        assert hits, f"{kind}: no {level} row in {errs}"
        assert all(e["file"] == str(path) for e in errs)
    if expect in ("damage", "damage-or-error") and outcome == "ok":
        assert any(e["level"] == "damage" for e in errs) or not summary.damage, errs
    if expect == "clean":
        assert not errs, f"{kind}: unexpected problems {errs}"

    if strict:  # strict: a recorded problem is an error, and nothing at all is written
        store2 = fresh("strict")
        before2 = snapshot(store2)
        try:
            ingest_recording(path, Storage(str(store2)), _strict(opts))
            strict_outcome = "ok"
        except RecordingError as exc:
            strict_outcome = "error"
            assert str(path) in str(exc)
        except Exception as exc:  # noqa: BLE001
            COUNTS["crashes"].append(
                f"{kind} (strict): {path.name}: {traceback.format_exc(limit=3)}"
            )
            raise AssertionError(f"{kind}: strict crash: {exc!r}") from exc
        if explained:
            assert strict_outcome == "error", f"{kind}: strict let problems through"
            assert snapshot(store2) == before2, f"{kind}: strict wrote something"
        else:
            assert strict_outcome == "ok", kind
        assert not leftovers(store2)
    return {"outcome": outcome, "rows": rows, "errors": errs, "summary": summary, "error": err}


def _strict(opts: IngestOptions) -> IngestOptions:
    from dataclasses import replace

    return replace(opts, strict=True)


def expect_clear(kind: str, exc_types, fn, *names: str) -> str:
    """fn() must raise one of exc_types with every one of `names` in its message."""
    try:
        fn()
    except exc_types as exc:
        record(kind, outcome="error")
        text = str(exc)
        for n in names:
            assert n in text, f"{kind}: {n!r} not in {text!r}"
        return text
    except Exception as exc:  # noqa: BLE001
        COUNTS["crashes"].append(f"{kind}: {type(exc).__name__}: {exc}")
        record(kind, outcome="crash")
        raise AssertionError(f"{kind}: crash {type(exc).__name__}: {exc}") from exc
    pytest.fail(f"{kind}: no error raised")
