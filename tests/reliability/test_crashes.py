"""SIGKILL mid-ingest, then rerun: the datasets equal an uninterrupted run's; two runs at once."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from peduncle.cli import main as cli
from peduncle.storage import Storage
from tests.recording import factory as F

from . import damage as DM
from .helpers import leftovers

REPO = Path(__file__).resolve().parents[2]
RUNNER = [sys.executable, "-m", "tests.reliability._kill_runner"]


def _trip(d: Path, cultivar: str = "ducati", seed: int = 0) -> Path:
    """Three recordings: one of 20 frames (two batches), one protobuf, one with a broken
    frame (so ingest_errors has rows too)."""
    meta = {**DM.META, "cultivar": cultivar}
    F.write(d / "a.mcap", F.make_frames(20, seed=seed + 1), F.Spec(metadata=meta))
    F.write(d / "b.mcap", F.make_frames(3, seed=seed + 2), F.Spec(family="protobuf", metadata=meta))
    msgs = DM.ros2_messages(F.make_frames(4, seed=seed + 3))
    msgs[3].fields["data"] = msgs[3].fields["data"][:-9]  # frame 1's colour is short
    DM.write_ros2(d / "c.mcap", msgs, meta)
    return d


def content(store: Path) -> dict:
    """What a run leaves: rows of each dataset (hashed, sorted), part files, leftovers."""
    st = Storage(str(store))
    out = {}
    for name in ("frames", "ingest_errors"):
        t = st.read(name)
        rows = sorted(
            hashlib.sha256(repr(sorted(r.items())).encode()).hexdigest() for r in t.to_pylist()
        )
        out[name] = rows
        if name == "frames":
            keys = [(r["recording_sha256"], r["stamp_ns"]) for r in t.to_pylist()]
            assert len(keys) == len(set(keys)), "duplicate rows"
    out["parts"] = sorted(
        str(p.relative_to(store)) for p in (store / "datasets").rglob("*.parquet")
    )
    return out


@pytest.fixture(scope="module")
def trip(tmp_path_factory):
    d = _trip(tmp_path_factory.mktemp("trip") / "in")
    # the state before the run: a.mcap once ingested under another cultivar (an override)
    prior = tmp_path_factory.mktemp("prior") / "storage"
    assert cli(["ingest", str(d / "a.mcap"), "--storage", str(prior), "--cultivar", "mercuno"]) == 0
    reference = tmp_path_factory.mktemp("ref") / "storage"
    shutil.copytree(prior, reference)
    # c.mcap has one bad frame: recorded in ingest_errors, the run still succeeds
    assert cli(["ingest", str(d), "--storage", str(reference)]) == 0
    ref = content(reference)
    assert len(ref["frames"]) == 20 + 3 + 3 and ref["ingest_errors"]
    return d, prior, ref


def _run(args: list[str], point: str = "none", n: int = 0, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [*RUNNER, point, str(n), "--", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        **kw,
    )


POINTS = [("write", 1), ("rename", 1), ("committed", 1), ("committed", 3), ("write", 3)]


@pytest.mark.parametrize("point,n", POINTS, ids=[f"{p}-{n}" for p, n in POINTS])
def test_sigkill_then_rerun_equals_an_uninterrupted_run(point, n, trip, tmp_path):
    d, prior, ref = trip
    store = tmp_path / "storage"
    shutil.copytree(prior, store)
    p = _run(["ingest", str(d), "--storage", str(store)], point, n)
    _, err = p.communicate(timeout=120)
    assert p.returncode == -9, err.decode()[-2000:]
    # killed: every part on disk is whole (readable), the run's temporary file may be left
    Storage(str(store)).read("frames")
    # rerun (the command line, in process): the same datasets as an uninterrupted run
    assert cli(["ingest", str(d), "--storage", str(store)]) == 0
    assert content(store) == ref
    assert not leftovers(store), leftovers(store)


def test_sigkill_after_delays(trip, tmp_path):
    d, prior, ref = trip
    t0 = time.perf_counter()
    plain = tmp_path / "plain"
    shutil.copytree(prior, plain)
    p = _run(["ingest", str(d), "--storage", str(plain)])
    p.communicate(timeout=120)
    total = time.perf_counter() - t0
    assert content(plain) == ref
    killed = 0
    for i, frac in enumerate((0.5, 0.7, 0.8, 0.9, 0.95)):
        store = tmp_path / f"s{i}"
        shutil.copytree(prior, store)
        p = _run(["ingest", str(d), "--storage", str(store)])
        time.sleep(total * frac)
        p.kill()
        p.communicate(timeout=60)
        killed += p.returncode == -9
        Storage(str(store)).read("frames")
        assert cli(["ingest", str(d), "--storage", str(store)]) == 0
        assert content(store) == ref and not leftovers(store)
    assert killed >= 1  # at least one run really died mid-way


# --------------------------------------------------------------------------- concurrency


def _both(a: list[str], b: list[str], point: str = "none", n: int = 0) -> tuple[int, int]:
    pa, pb = _run(a, point, n), _run(b, point, n)
    ea, eb = pa.communicate(timeout=180)[1], pb.communicate(timeout=180)[1]
    assert b"Traceback" not in ea + eb, (ea + eb).decode()[-3000:]
    return pa.returncode, pb.returncode


def test_same_trip_twice_at_once(trip, tmp_path):
    d, prior, ref = trip
    store = tmp_path / "storage"
    shutil.copytree(prior, store)
    args = ["ingest", str(d), "--storage", str(store)]
    assert _both(args, args, "slow", 2) == (0, 0)
    assert content(store) == ref and not leftovers(store)


def test_two_cultivars_at_once(tmp_path):
    dd = _trip(tmp_path / "ducati", "ducati", seed=10)
    dm = _trip(tmp_path / "mercuno", "mercuno", seed=20)
    ref = tmp_path / "ref"
    assert cli(["ingest", str(dd), "--storage", str(ref)]) == 0
    assert cli(["ingest", str(dm), "--storage", str(ref)]) == 0
    store = tmp_path / "storage"
    codes = _both(
        ["ingest", str(dd), "--storage", str(store)],
        ["ingest", str(dm), "--storage", str(store)],
        "slow",
        2,
    )
    assert codes == (0, 0)
    assert content(store) == content(ref) and not leftovers(store)


def test_conflicting_overrides_at_once_leave_one_copy(trip, tmp_path):
    """The same recording moved to two cultivars at once: one wins, nothing is lost twice."""
    d, _, _ = trip
    store = tmp_path / "storage"
    rec = str(d / "a.mcap")
    codes = _both(
        ["ingest", rec, "--storage", str(store), "--cultivar", "ducati"],
        ["ingest", rec, "--storage", str(store), "--cultivar", "mercuno"],
        "slow",
        3,
    )
    assert codes == (0, 0)
    t = Storage(str(store)).read("frames")
    assert t.num_rows == 20 and len(set(t.column("cultivar").to_pylist())) == 1
    assert len(list((store / "datasets" / "frames").rglob("*.parquet"))) == 1
    assert not leftovers(store)
