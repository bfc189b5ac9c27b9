"""SIGKILL the field-trip flow (``peduncle run field-trip``) at several points in turn, then rerun:
the storage root equals an uninterrupted run's (dataset rows, part files, model artefacts with equal
weights, reports, exports), no duplicate rows, no temporary files; two runs of the same trip at
once on one root both succeed with that same result.

The runs use the tiny trip (1 recording x 3 frames) and the fast configuration of
``tests/test_flows_field_trip.py``. The killed runs are subprocesses
(``tests/reliability/_flow_kill_runner.py``) talking to this session's Prefect test server; the
reference run and the reruns run in this process.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from peduncle.cli import main as cli
from peduncle.storage import Storage
from tests.test_flows_field_trip import FAST, TIMINGS, dataset_digest

REPO = Path(__file__).resolve().parents[2]
RUNNER = [sys.executable, "-m", "tests.reliability._flow_kill_runner"]
SETS = [a for s in FAST for a in ("--set", s)]


def _args(inbox: Path, store: Path) -> list[str]:
    return [*SETS, "run", "field-trip", "--inbox", str(inbox), "--storage", str(store)]


def _volatile(key: str) -> bool:
    """Measured (timings, dates) or where the run was (the storage root's path)."""
    return key in TIMINGS or "seconds" in key or key.endswith("_at") or key == "storage"


def _strip(value):
    """`value` less its measured fields (timings, dates), recursively."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if not _volatile(k)}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _arrays(path: Path) -> dict[str, np.ndarray]:
    """The numbers of a model file: torch weights (weights only) or npz arrays."""
    if path.suffix == ".pt":
        import torch

        state = torch.load(path, map_location="cpu", weights_only=True)
        return {k: v.numpy() for k, v in state.items()}
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def orphans(root: Path) -> list[str]:
    """Temporary or hidden files and folders anywhere under a storage root (lock files aside)."""
    return sorted(
        str(p.relative_to(root))
        for p in root.rglob("*")
        if ".locks" not in p.parts and (p.name.startswith(".") or p.name.endswith(".tmp"))
    )


def differences(a, b, at: str = "") -> list[str]:
    """Where two states differ (readable failures)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{at}/{k}: only in one" for k in sorted(set(a) ^ set(b), key=str)]
        for k in sorted(set(a) & set(b), key=str):
            out += differences(a[k], b[k], f"{at}/{k}")
        return out
    return [] if a == b else [f"{at}: {str(a)[:200]} != {str(b)[:200]}"]


def state(root: Path) -> dict:
    """What a run leaves in a storage root, less what is measured (timings, dates)."""
    s = Storage(str(root))
    out: dict = {"datasets": {}, "models": {}, "reports": {}, "exports": {}}
    for d in sorted((root / "datasets").iterdir()):
        if d.name.startswith("."):
            continue
        rows = s.read(d.name).num_rows
        out["datasets"][d.name] = (rows, dataset_digest(s, d.name, TIMINGS))
    out["parts"] = sorted(str(p.relative_to(root)) for p in root.rglob("*.parquet"))
    frames = s.read("frames", columns=["recording_sha256", "stamp_ns"]).to_pylist()
    keys = [(r["recording_sha256"], r["stamp_ns"]) for r in frames]
    assert len(keys) == len(set(keys)), "duplicate frames"
    for model in sorted(p for p in (root / "models").iterdir() if p.name != ".locks"):
        versions = {}
        for v in sorted(p for p in model.iterdir() if p.is_dir()):
            files = {}
            for f in sorted(v.iterdir()):
                if f.name == "manifest.json":
                    files[f.name] = _strip(json.loads(f.read_text()))
                elif f.suffix in (".pt", ".npz"):
                    files[f.name] = {k: _sha(a.tobytes()) for k, a in _arrays(f).items()}
                else:
                    files[f.name] = _sha(f.read_bytes())
            versions[v.name] = files
        latest = (model / "LATEST").read_text().strip()
        out["models"][model.name] = {"latest": latest, "versions": versions}
    for f in sorted((root / "reports").rglob("*")):
        if not f.is_file():
            continue
        name = str(f.relative_to(root))
        if f.suffix == ".json":
            out["reports"][name] = _strip(json.loads(f.read_text()))
        elif f.suffix == ".csv":
            rows = csv.DictReader(io.StringIO(f.read_text()))
            out["reports"][name] = [_strip(r) for r in rows]
        else:  # html: its text quotes timings
            out["reports"][name] = f.stat().st_size > 0
    for f in sorted((root / "exports").rglob("*")):
        if f.is_file():
            out["exports"][str(f.relative_to(root))] = _sha(f.read_bytes())
    out["orphans"] = orphans(root)
    return out


@pytest.fixture(scope="module")
def env(prefect_harness):
    """The subprocesses' environment: this session's Prefect server (no server per run)."""
    from prefect.settings import PREFECT_API_URL

    return {
        **os.environ,
        "PREFECT_API_URL": PREFECT_API_URL.value(),
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "PREFECT_LOGGING_TO_API_ENABLED": "false",
    }


@pytest.fixture(scope="module")
def reference(sim_trip, tmp_path_factory, env):  # noqa: ARG001 - env: the harness is up
    """An uninterrupted run, in this process."""
    root = tmp_path_factory.mktemp("flow-ref") / "storage"
    assert cli(_args(sim_trip, root)) == 0
    ref = state(root)
    assert set(ref["models"]) == {"miniinception-all", "pfh-svm-all", "pepper-hsv"}
    assert ref["datasets"]["detections"][0] > 0 and len(ref["exports"]) == 2
    assert not ref["orphans"], ref["orphans"]
    return ref


def _start(point: str, inbox: Path, store: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [*RUNNER, point, "--", *_args(inbox, store)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


# what each kill leaves behind before the rerun (a sign the kill landed where it was meant to)
POINTS = {
    "points": lambda root: (
        (root / "datasets" / "points").is_dir() and not (root / "datasets" / "rois").exists()
    ),
    "model": lambda root: (
        any(p.name.startswith(".v") for p in (root / "models").rglob(".*"))
        and not (root / "models" / "miniinception-all" / "LATEST").exists()
    ),
    "export": lambda root: (
        any((root / "exports").rglob(".*.tmp"))
        and not any((root / "datasets" / "detections").rglob("model=pfh-svm-all"))
    ),
    "report": lambda root: any((root / "reports").rglob(".*.tmp")),
}


def test_sigkill_at_each_point_in_turn_then_rerun_equals_an_uninterrupted_run(
    sim_trip, reference, env, tmp_path
):
    """One root, killed at each point in turn: each run resumes what the killed one before it
    left, then dies at the next point; the last, uninterrupted rerun must leave what one
    uninterrupted run leaves. (One chain instead of a kill and a full rerun per point: every
    kill's leftovers must still be healed by a later run, at a third of the flow runs.)"""
    store = tmp_path / "storage"
    for point, left_behind in POINTS.items():
        p = _start(point, sim_trip, store, env)
        _, err = p.communicate(timeout=300)
        assert p.returncode == -9, f"{point}: {err.decode()[-3000:]}"
        assert left_behind(store), (point, orphans(store))
    assert cli(_args(sim_trip, store)) == 0  # the rerun, in this process
    diff = differences(state(store), reference)
    assert not diff, diff


def test_same_trip_twice_at_once(sim_trip, reference, env, tmp_path):
    """Two runs of the same trip start together on an empty root: both succeed (no task even
    retried), and the root holds what one uninterrupted run leaves."""
    store = tmp_path / "storage"
    a, b = (_start("none", sim_trip, store, env) for _ in range(2))
    ea, eb = a.communicate(timeout=300)[1], b.communicate(timeout=300)[1]
    assert (a.returncode, b.returncode) == (0, 0), (ea + eb).decode()[-6000:]
    assert b"Traceback" not in ea + eb, (ea + eb).decode()[-6000:]  # no task failed and retried
    diff = differences(state(store), reference)
    assert not diff, diff


def _servers_on(port: str) -> list[str]:
    """The live processes serving the Prefect API on `port` (Linux: read from /proc)."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        with contextlib.suppress(OSError):
            args = cmdline.read_bytes().split(b"\0")
            if b"uvicorn" in args and port.encode() in args:
                found.append(cmdline.parent.name)
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="reads /proc")
@pytest.mark.parametrize(("point", "code"), [("term-group", 143), ("kill-group", -9)])
def test_signal_to_the_process_group_with_the_embedded_server(sim_trip, tmp_path, point, code):
    """SIGTERM (or SIGKILL) to the whole process group in training, with Prefect's embedded
    server (no PREFECT_API_URL): SIGTERM exits 143 within seconds (once the server died with the
    group and the run hung, retrying its API calls); after either, no server is left running."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), PREFECT_SERVER_ANALYTICS_ENABLED="false")
    p = subprocess.Popen(
        [*RUNNER, point, "--", *_args(sim_trip, tmp_path / "storage")],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the signal reaches it, not pytest
    )
    try:
        _, err = p.communicate(timeout=400)  # the hang: minutes (each API call retried)
        ended = time.time()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, 9)
    text = err.decode()
    assert p.returncode == code, text[-3000:]
    signalled = re.search(r"signalled at ([\d.]+)", text)
    assert signalled, text[-3000:]
    if code == 143:
        assert "error: terminated: what was written before is kept" in text, text[-3000:]
        assert ended - float(signalled[1]) < 30, text[-3000:]  # ~3 s here
    port = re.search(r"Starting temporary server on http://127\.0\.0\.1:(\d+)", text)
    assert port, text[-3000:]
    deadline = time.monotonic() + 15  # the server's own shutdown, after a SIGKILL
    while _servers_on(port[1]) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _servers_on(port[1]), "the embedded server outlived the run"


# ------------------------------------------------- the pieces, fast (no flow, no subprocess run)


def test_model_saved_by_two_processes_at_once(tmp_path):
    """The same model version saved over and over by two processes: no error, the version and
    LATEST always whole, nothing temporary left."""
    import multiprocessing

    from peduncle import artefacts

    from ._saver import save_loop

    with multiprocessing.get_context("spawn").Pool(2) as pool:
        assert pool.starmap(save_loop, [(str(tmp_path), 25)] * 2) == [25, 25]
    path = artefacts.resolve(Storage(tmp_path), "pfh-svm-all")
    assert path is not None and path.endswith("/v000000000001")
    path = Path(path)
    assert sorted(p.name for p in path.iterdir()) == ["manifest.json", "svm.npz"]
    assert not orphans(tmp_path), orphans(tmp_path)


def test_temporaries_of_dead_writers_are_swept_live_ones_kept(tmp_path):
    import fcntl

    from peduncle import artefacts
    from peduncle.storage import atomic_file

    old = time.time() - 60
    model = tmp_path / "models" / "pfh-svm-all"
    dead, live = model / ".v1.dead", model / ".v1.live"
    for d in (dead, live):
        d.mkdir(parents=True)
        (d / "svm.npz").write_bytes(b"half")
    (model / ".LATEST.tmp").write_text("v1")
    fd = os.open(live, os.O_RDONLY)  # a writer still at work
    fcntl.flock(fd, fcntl.LOCK_EX)
    reports = tmp_path / "reports" / "t"
    reports.mkdir(parents=True)
    exited = subprocess.Popen([sys.executable, "-c", "pass"])
    exited.wait()
    crashed = f".x.html.{exited.pid}-0123abcd.tmp"  # just written by a process that has exited
    alive = f".x.html.{os.getppid()}-0123abcd.tmp"  # just written by a live process
    for name in ("dead", "live", "fresh"):
        (reports / f".x.html.{name}.tmp").write_bytes(b"half")
    for name in (crashed, alive):
        (reports / name).write_bytes(b"half")
    os.utime(reports / ".x.html.dead.tmp", (old, old))
    os.utime(reports / ".x.html.live.tmp", (old, old))
    rfd = os.open(reports / ".x.html.live.tmp", os.O_RDONLY)
    fcntl.flock(rfd, fcntl.LOCK_EX)
    try:
        artefacts.save(Storage(tmp_path), "pfh-svm-all", "v1", lambda d: None, {})
        with atomic_file(reports / "x.html") as fh:
            fh.write(b"whole")
        assert sorted(p.name for p in model.iterdir()) == [".v1.live", "LATEST", "v1"]
        assert sorted(p.name for p in reports.iterdir()) == sorted(
            [
                alive,  # just created by a live process: maybe a writer about to lock it
                ".x.html.fresh.tmp",  # the same, its writer unknown
                ".x.html.live.tmp",
                "x.html",
            ]
        )
        assert (reports / "x.html").read_bytes() == b"whole"
    finally:
        os.close(fd)
        os.close(rfd)
