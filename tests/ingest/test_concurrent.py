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
