"""Concurrent ingests of one recording on one storage root (sweep 11)."""

from __future__ import annotations

import fcntl
import shutil
import threading

from peduncle.datasets import FRAMES
from peduncle.ingest import recordings as R
from peduncle.ingest.recordings import IngestOptions, ingest_recording
from peduncle.storage import Storage


def test_concurrent_ingest_without_annotations_keeps_the_other_runs_labels(
    sim_trip, tmp_path, monkeypatch
):
    """Sweep 11: `ingest --annotations A & ingest &` of one trip left ducati with 0 labelled
    frames in 1 of 3 runs, both exiting 0: the run without annotations read the stored labels
    (none yet), the other committed its labelled part, then the first replaced it unlabelled.
    Here that interleaving is forced: the run without annotations, right after reading what is
    stored, lets the annotated run go on until it has committed or waits for a lock the first
    holds (the fix: the recording's lock, from that read to the commit)."""
    trip = tmp_path / "trip"
    shutil.copytree(sim_trip, trip)
    [rec] = (trip / "recordings").glob("*.mcap")
    root = str(tmp_path / "st")
    annotated = threading.Event()  # the annotated run committed, or waits for a held lock
    plain_read = threading.Event()  # the run without annotations read the stored labels
    outcome: dict = {}

    real_flock, real_stored = fcntl.flock, R.stored_frames

    def flock(fd, op):
        try:
            return real_flock(fd, op)
        except BlockingIOError:
            if threading.current_thread().name == "annotated":
                annotated.set()  # it would wait here: a lock the other run holds
            raise

    def stored_frames(storage, sha, stem, facts):
        out = real_stored(storage, sha, stem, facts)
        if threading.current_thread().name == "plain":
            plain_read.set()
            assert annotated.wait(60), "the annotated ingest neither committed nor waited"
        return out

    monkeypatch.setattr(fcntl, "flock", flock)
    monkeypatch.setattr(R, "stored_frames", stored_frames)

    def run(name: str, opts: IngestOptions) -> None:
        try:
            outcome[name] = ingest_recording(rec, Storage(root), opts)
        except BaseException as exc:  # noqa: BLE001 - the test says which run failed
            outcome[name] = exc
        finally:
            if name == "annotated":
                annotated.set()

    plain = threading.Thread(target=run, name="plain", args=("plain", IngestOptions()))
    plain.start()
    assert plain_read.wait(60)
    ann = IngestOptions(annotations=str(trip / "annotations"))
    other = threading.Thread(target=run, name="annotated", args=("annotated", ann))
    other.start()
    plain.join(120)
    other.join(120)
    assert not plain.is_alive() and not other.is_alive()
    assert all(s.ok for s in outcome.values()), outcome
    assert outcome["annotated"].labelled == 3
    labels = Storage(root).read(FRAMES, columns=["labels"]).column("labels").to_pylist()
    assert len(labels) == 3 and all(v is not None for v in labels)  # before: 0 labelled


def _first_reads_then_waits(monkeypatch, read):
    """`read` wrapped so that the thread named "first", right after its first read of what is
    stored, waits until the thread "second" has finished or waits for a lock the first holds.
    Returns the two events (first_read, second_done) and the wrapper."""
    second_done, first_read = threading.Event(), threading.Event()
    real_flock = fcntl.flock

    def flock(fd, op):
        try:
            return real_flock(fd, op)
        except BlockingIOError:
            if threading.current_thread().name == "second":
                second_done.set()  # it would wait here: a lock the first run holds
            raise

    def patched(*args, **kwargs):
        out = read(*args, **kwargs)
        if threading.current_thread().name == "first" and not first_read.is_set():
            first_read.set()
            assert second_done.wait(60), "the second ingest neither finished nor waited"
        return out

    monkeypatch.setattr(fcntl, "flock", flock)
    return first_read, second_done, patched


def _race(first, second, first_read, second_done) -> dict:
    outcome: dict = {}

    def run(name: str, fn) -> None:
        try:
            outcome[name] = fn()
        except BaseException as exc:  # noqa: BLE001 - the test says which run failed
            outcome[name] = exc
        finally:
            if name == "second":
                second_done.set()

    a = threading.Thread(target=run, name="first", args=("first", first))
    a.start()
    assert first_read.wait(60)
    b = threading.Thread(target=run, name="second", args=("second", second))
    b.start()
    a.join(120)
    b.join(120)
    assert not a.is_alive() and not b.is_alive()
    return outcome


def test_concurrent_ingests_of_two_files_of_one_name_keep_one(tmp_path, monkeypatch):
    """Two robots' `run_000.mcap` (other bytes) ingested into one trip at once: both were kept,
    two recordings of one name (one after the other, the second replaces the first). The name's
    lock makes them take turns: the second replaces the first, as it would after it."""
    from tests.recording import factory as F

    a = F.write(tmp_path / "A" / "r.mcap", F.make_frames(2, seed=1))
    b = F.write(tmp_path / "B" / "r.mcap", F.make_frames(2, seed=2))
    root = str(tmp_path / "st")
    first_read, second_done, patched = _first_reads_then_waits(monkeypatch, R.stored_frames)
    monkeypatch.setattr(R, "stored_frames", patched)
    outcome = _race(
        lambda: ingest_recording(a, Storage(root), IngestOptions()),
        lambda: ingest_recording(b, Storage(root), IngestOptions()),
        first_read,
        second_done,
    )
    assert all(s.ok for s in outcome.values()), outcome
    rows = Storage(root).read(FRAMES, columns=["recording", "recording_sha256"]).to_pylist()
    assert len({r["recording_sha256"] for r in rows}) == 1, rows  # before: both, 4 rows
    assert len(rows) == 2 and outcome["second"].replaced  # the second replaced the first


def test_concurrent_image_imports_of_one_name_keep_one(tmp_path, monkeypatch):
    """`ingest-images` of two folders holding `im0.png` (other bytes) into one trip at once:
    both were kept. The trip's images lock makes them take turns."""
    from peduncle.ingest.images import ingest_images
    from tests.colour_images import write_labelled_images

    one = write_labelled_images(tmp_path / "one", 1, seed=1)
    two = write_labelled_images(tmp_path / "two", 1, seed=2)
    root = str(tmp_path / "st")

    real_read = Storage.read  # its first read: of the stored images
    first_read, second_done, patched = _first_reads_then_waits(monkeypatch, real_read)
    monkeypatch.setattr(Storage, "read", patched)

    def run(folder):
        return lambda: ingest_images(
            folder, folder / "labels.csv", Storage(root), cultivar="ducati", trip="t"
        )

    outcome = _race(run(one), run(two), first_read, second_done)
    assert not any(isinstance(s, BaseException) for s in outcome.values()), outcome
    rows = real_read(Storage(root), FRAMES, columns=["recording", "recording_sha256"]).to_pylist()
    assert [r["recording"] for r in rows] == ["im0"], rows  # before: im0 twice
