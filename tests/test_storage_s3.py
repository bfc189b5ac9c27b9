"""An S3 storage root against a real S3 endpoint (moto's server on localhost, `s3_server`): the
whole pipeline through the `peduncle` command writes every output into the bucket and nothing on
the local disk, and the commit locks (lock objects written with conditional puts) keep writers
of one dataset apart, across processes, and are taken over when their writer died."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from peduncle.storage import DATASETS, LOCKS_DIR, LockError, Storage

KEY = "cd" * 16
# the tiniest training the CLI allows (as in tests/test_storage_urls.py)
SMALL = ["--set", "evaluation.split=all"]


def _objects(root) -> set[str]:
    """Every object under the root, relative to it."""
    import s3fs

    fs = s3fs.S3FileSystem(skip_instance_cache=True)
    prefix = f"{root.bucket}/peduncle/"
    return {p.removeprefix(prefix) for p in fs.find(prefix)}


def _tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_the_pipeline_through_the_cli_writes_only_into_the_bucket(s3_root, sim_trip, tmp_path):
    """ingest -> build -> train -> detect (+ exports) -> evaluate -> report, each a `peduncle`
    process in an empty working directory with an empty home and its own temp dir: every output
    lands in the bucket, the paths printed are s3:// URLs, and nothing stays on the local disk."""
    cwd, home, tmp = (tmp_path / d for d in ("cwd", "home", "tmp"))
    for d in (cwd, home, tmp):
        d.mkdir()
    # matplotlib keeps a font cache under the home (a user cache, not an output): put it aside
    mpl = tmp_path / "matplotlib-cache"
    env = {
        "PATH": os.environ["PATH"],
        "HOME": str(home),
        "TMPDIR": str(tmp),
        "PYTHONDONTWRITEBYTECODE": "1",
        "MPLCONFIGDIR": str(mpl),
        "COLUMNS": "400",  # rich wraps its messages (stderr) at the terminal's width
        **s3_root.env,
    }
    storage = ["--storage", str(s3_root)]
    trip = "2026-03-02"

    def peduncle(*args: str) -> str:
        t0 = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-m", "peduncle.cli", *SMALL, *args, *storage],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        assert done.returncode == 0, f"peduncle {' '.join(args)}:\n{done.stdout}\n{done.stderr}"
        leftovers = _tree(tmp)
        assert not leftovers, f"peduncle {args[0]} left temporary files: {leftovers}"
        print(f"peduncle {args[0]}: {time.perf_counter() - t0:.1f} s")  # shown with -s
        return done.stdout + done.stderr  # messages go to stderr, tables to stdout

    peduncle("ingest", str(sim_trip / "recordings"), "--annotations", str(sim_trip / "annotations"))
    peduncle("build", "--fruit-labels", str(sim_trip / "ground_truth"))
    out = peduncle("train", "--model", "colour-only")
    assert f"artefact: {s3_root}/models/colour-only-all/v" in out
    out = peduncle("detect", "--model", "colour-only-all", "--ply")
    assert f"Foxglove: {s3_root}/exports/{trip}/colour-only-all.mcap" in out
    peduncle("evaluate", "--ground-truth", str(sim_trip / "ground_truth"))
    out = peduncle("report", "--trip", trip)
    assert f"wrote {s3_root}/reports/{trip}/all.html" in out

    objects = _objects(s3_root)
    for name in ("frames", "rois", "points", "detections", "metrics", "ground_truth"):
        assert any(o.startswith(f"datasets/{name}/") and o.endswith(".parquet") for o in objects)
    assert "models/colour-only-all/LATEST" in objects
    assert any(o.startswith("models/pepper") and o.endswith("/manifest.json") for o in objects)
    for f in ("all.html", "ducati.html", "summary.json", "headline.csv"):
        assert f"reports/{trip}/{f}" in objects
    assert f"exports/{trip}/colour-only-all.mcap" in objects
    assert any(o.startswith(f"exports/{trip}/colour-only-all-ply/") for o in objects)
    # no temporary file and no lock object left behind: every lock was released
    assert not [o for o in objects if any(part.startswith(".") for part in o.split("/"))]
    # nothing local: not in the working directory, the home, or a storage/ folder anywhere
    assert _tree(cwd) == [] and _tree(home) == [] and _tree(tmp) == []


# --------------------------------------------------------------------------- locks

HOLDER = """
import sys
from peduncle.storage import Storage
s = Storage(sys.argv[1])
with s.lock("datasets", "frames"):
    print("held", flush=True)
    sys.stdin.readline()  # until the test says so (or forever, till it is killed)
print("released", flush=True)
"""


def _holder(root) -> subprocess.Popen:
    """Another process holding the frames dataset's lock until its stdin gets a line."""
    p = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(root)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, **root.env},
    )
    assert p.stdout.readline().strip() == "held"
    return p


def _tell(p: subprocess.Popen, line: str) -> None:
    p.stdin.write(line + "\n")
    p.stdin.flush()


def _lock_record(storage: Storage) -> dict | None:
    path = storage.lock_path(DATASETS, "frames")
    try:
        return json.loads(storage._s3_client().cat_file(path))
    except FileNotFoundError:
        return None


def _row(**kw):
    return {"recording": "r", "split": "test", "seed": 1, **kw}


def test_a_second_writer_waits_for_the_lock_then_is_refused_naming_the_holder(s3_root):
    holder = _holder(s3_root)
    try:
        s = Storage(s3_root)
        record = _lock_record(s)
        assert record["pid"] == holder.pid and record["holds"] == "datasets/frames"
        s.lock_wait_s = 0.5
        t0 = time.monotonic()
        with pytest.raises(LockError) as refused:
            with s.lock(DATASETS, "frames"):
                pass
        assert time.monotonic() - t0 >= 0.5  # it waited before giving up
        msg = str(refused.value)
        assert f"{s3_root}/datasets/{LOCKS_DIR}/frames.lock" in msg
        assert f"pid {holder.pid} on " in msg and "another writer" in msg
        # another dataset's lock is free meanwhile
        s.replace("splits", KEY, [_row()], cultivar="ducati", trip="t")

        # a writer that waits long enough gets the lock once the holder lets go
        s.lock_wait_s = 30.0
        threading.Timer(0.5, _tell, (holder, "go")).start()
        t0 = time.monotonic()
        with s.lock(DATASETS, "frames"):
            waited = time.monotonic() - t0
            assert _lock_record(s)["pid"] == os.getpid()
        assert 0.4 <= waited < 10
        assert holder.wait(timeout=30) == 0 and holder.stdout.read().strip() == "released"
        assert _lock_record(s) is None  # released: the object is gone
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()


def test_a_dead_writers_lock_is_taken_over_at_once(s3_root):
    holder = _holder(s3_root)  # its lock expires in a minute, but it dies now
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    s = Storage(s3_root)
    assert _lock_record(s)["pid"] == holder.pid  # left behind
    s.lock_wait_s = 5.0
    t0 = time.monotonic()
    s.replace("frames", KEY, [], cultivar="ducati", trip="t")  # a commit: takes the lock
    assert time.monotonic() - t0 < 5
    assert _lock_record(s) is None


def test_an_expired_lock_is_taken_over_and_a_live_one_of_another_host_is_not(s3_root):
    s = Storage(s3_root)
    s.lock_wait_s = 0.3
    path = s.lock_path(DATASETS, "frames")
    record = {"holds": "datasets/frames", "host": "elsewhere", "pid": 1, "renewed": "?"}
    s3 = s._s3_client()
    s3.pipe_file(path, json.dumps({**record, "expires": time.time() + 60}).encode())
    with pytest.raises(LockError, match="pid 1 on elsewhere"):
        with s.lock(DATASETS, "frames"):
            pass
    s3.pipe_file(path, json.dumps({**record, "expires": time.time() - 1}).encode())
    with s.lock(DATASETS, "frames"):
        assert _lock_record(s)["host"] != "elsewhere"
    s3.pipe_file(path, b"not a lock record")  # damaged: taken over too
    with s.lock(DATASETS, "frames"):
        pass
    assert _lock_record(s) is None


def test_a_long_commit_renews_its_lock_and_a_lost_one_is_reported(s3_root):
    s, other = Storage(s3_root), Storage(s3_root)
    for st in (s, other):
        # a TTL a loaded machine still renews within (renewals every 0.5 s, each a round trip)
        st.lock_ttl_s, st.lock_wait_s = 1.5, 0.3
    path = s.lock_path(DATASETS, "frames")
    with s.lock(DATASETS, "frames"):
        first = _lock_record(s)["expires"]
        time.sleep(3.2)  # over two TTLs: renewed meanwhile, so still not stale
        assert _lock_record(s)["expires"] > first + 1.5
        with pytest.raises(LockError, match="locked by another writer"):
            with other._object_lock(path, "datasets/frames"):  # as another process would
                pass
    assert _lock_record(s) is None

    with pytest.raises(LockError, match="taken over while it held it"):
        with s.lock(DATASETS, "frames"):
            # someone took it (this writer looked dead to them): the holder learns on renewal
            s._s3_client().pipe_file(
                path, json.dumps({"host": "elsewhere", "pid": 7, "expires": 0}).encode()
            )
            time.sleep(1.2)  # over two renewal periods
    assert _lock_record(s)["host"] == "elsewhere"  # not deleted: it is the other writer's


def test_locations_come_back_in(s3_root):
    s = Storage(s3_root)
    path = s.report_path("t1", "all.html")
    s.write_bytes(s.location(path), b"<html>")
    assert s.location(path) == f"{s3_root}/reports/t1/all.html"
    assert s.fs_path(s.location(path)) == path
    assert s.is_file(s.location(path)) and s.read_bytes(path) == b"<html>"


WRITER = """
import sys
from peduncle.storage import Storage
s = Storage(sys.argv[1])
for i in range(int(sys.argv[3])):
    s.replace("splits", sys.argv[2], [{"recording": f"r{i}", "split": "test", "seed": i}],
              cultivar=("ducati", "mercuno")[i % 2], trip="t")
"""


def test_two_processes_committing_one_key_leave_exactly_one_part(s3_root):
    """Each commit moves the key's part into its partition and deletes it from the others;
    interleaved, two writers could keep both parts or delete both. Under the lock the key ends
    in exactly one part, whole."""
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, str(s3_root), KEY, "6"], env={**os.environ, **root_env}
        )
        for root_env in (s3_root.env, s3_root.env)
    ]
    assert [w.wait(timeout=120) for w in writers] == [0, 0]
    s = Storage(s3_root)
    parts = [
        o for o in _objects(s3_root) if o.startswith("datasets/splits/") and not o.endswith("/")
    ]  # (the folders are marker objects)
    assert len(parts) == 1 and parts[0].endswith(f"/{KEY}.parquet"), parts
    assert s.read("splits").num_rows == 1
