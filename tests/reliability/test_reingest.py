"""Re-ingesting recordings: labels are never lost or duplicated silently.

A second `peduncle ingest` of a trip (without its annotations, with a folder that does not exist,
with masks that match nothing, of a re-exported file, of a fixed file) keeps, replaces or
reports; each test fails without its fix (sweep 2: F1, F2, F12, F13, F25, F26, F29).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import unicodedata
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from peduncle.cli import main
from peduncle.datasets import FRAMES, INGEST_ERRORS
from peduncle.hashing import file_sha256
from peduncle.ingest.recordings import IngestOptions, ingest_paths, ingest_recording
from peduncle.recording.reader import RecordingError
from peduncle.storage import Storage
from tests.recording import factory as F

from . import damage as DM
from .counts import record
from .helpers import leftovers, snapshot

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def trip(sim_trip, tmp_path):
    """A copy of the session's simulated trip (one recording of 3 frames, annotated)."""
    out = tmp_path / "trip"
    shutil.copytree(sim_trip, out)
    [rec] = (out / "recordings").glob("*.mcap")
    return out, rec


def _frames(storage: Storage) -> list[dict]:
    cols = ["recording", "recording_sha256", "stamp_ns", "labels"]
    return sorted(storage.read(FRAMES, columns=cols).to_pylist(), key=lambda r: r["stamp_ns"])


def _errors(storage: Storage) -> list[dict]:
    if not storage.keys(INGEST_ERRORS):
        return []
    return storage.read(INGEST_ERRORS).to_pylist()


def _ingest(capsys, *args: str) -> tuple[int, dict, str]:
    """`peduncle --json ingest ...`: exit status, the JSON summary, stderr."""
    rc = main(["--json", "ingest", *args])
    out = capsys.readouterr()
    return rc, json.loads(out.out) if out.out.strip() else {}, out.err


def reexport(
    src: Path,
    dst: Path,
    compression: CompressionType = CompressionType.LZ4,
    since_ns: int = 0,
    other_pixels: tuple[str, ...] = (),
    more_metadata: tuple[tuple[str, dict], ...] = (),
) -> Path:
    """The same messages, metadata, schemas and channels in other bytes (other chunk
    compression), as `mcap` tools or a re-recording write them; `since_ns`: trimmed, only the
    messages logged from then on; `other_pixels`: the topics (raw images) some of whose pixels
    are changed (colour alone: a copy whose colour was re-encoded; colour and depth: another
    scene on the same clock, as recordings on a simulated clock have); `more_metadata`: records
    written after the file's own."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        messages = [(c.id, m) for _, c, m in reader.iter_messages(log_time_order=False)]
    with open(dst, "wb") as out:
        w = Writer(out, compression=compression, chunk_size=256 * 1024)
        w.start(profile="ros2", library="reexport")
        schemas = {
            s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()
        }
        channels = {
            c.id: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
            for c in summary.channels.values()
        }
        for name, md in [*metadata, *more_metadata]:
            w.add_metadata(name, md)
        for cid, m in messages:
            data = m.data
            if summary.channels[cid].topic in other_pixels:
                mid = len(data) // 2  # pixels in the middle of the image (its bottom rows may
                # be out of depth range, stored as 0 however they are changed)
                data = (
                    data[:mid]
                    + bytes(b ^ 0x0F for b in data[mid : mid + 3000])
                    + data[mid + 3000 :]
                )
            if m.log_time >= since_ns:
                w.add_message(channels[cid], m.log_time, data, m.publish_time)
        w.finish()
    assert file_sha256(dst) != file_sha256(src)
    return dst


# --------------------------------------------------------------------------- F2


def test_reingest_without_annotations_keeps_the_labels(trip, tmp_path, capsys):
    folder, rec = trip
    store = str(tmp_path / "st")
    ann = str(folder / "annotations")
    assert (
        _ingest(capsys, str(folder / "recordings"), "--annotations", ann, "--storage", store)[0]
        == 0
    )
    before = _frames(Storage(store))
    assert len(before) == 3 and all(r["labels"] is not None for r in before)

    # forgot --annotations: before, 3 labelled -> 0, exit 0, not a word
    rc, said, err = _ingest(capsys, str(folder / "recordings"), "--storage", store)
    assert rc == 0
    assert _frames(Storage(store)) == before
    [s] = said["recordings"]
    assert (s["labelled"], s["labels_kept"]) == (3, 3)
    assert "kept the labels of 3 frame(s)" in err

    # an annotations folder without one for this recording: the same rule
    other = tmp_path / "other-annotations"
    (other / "another_recording").mkdir(parents=True)
    shutil.copy(next((folder / "annotations").rglob("*.png")), other / "another_recording")
    rc, said, _ = _ingest(capsys, str(rec), "--annotations", str(other), "--storage", store)
    assert said["recordings"][0]["labels_kept"] == 3 and _frames(Storage(store)) == before

    # the recording's own folder decides: a mask removed is a label removed
    masks = sorted((folder / "annotations" / rec.stem).glob("*.png"))
    masks[0].unlink()
    rc, said, err = _ingest(capsys, str(rec), "--annotations", ann, "--storage", store)
    assert rc == 0 and said["recordings"][0]["labelled"] == 2
    # sweep 6, L9 / 6b, M11: once without a word ("labels_dropped": 0)
    assert said["recordings"][0]["labels_removed"] == 1
    assert "1 labelled frame(s) have no mask in the annotation folder" in " ".join(err.split())
    after = _frames(Storage(store))
    assert [r["labels"] is None for r in after] == [
        not (folder / "annotations" / rec.stem / f"{r['stamp_ns']}.png").exists() for r in before
    ]
    assert sum(r["labels"] is None for r in after) == 1
    record("reingest-keeps-labels", outcome="ok")


def test_the_ingest_flow_keeps_the_labels_too(trip, tmp_path, prefect_harness):
    from peduncle_flows.ingest import ingest_flow

    folder, _ = trip
    store = str(tmp_path / "st")
    ingest_flow(
        [str(folder / "recordings")], storage=store, annotations=str(folder / "annotations")
    )
    before = _frames(Storage(store))
    [s] = ingest_flow([str(folder / "recordings")], storage=store)
    assert (s["labelled"], s["labels_kept"]) == (3, 3)
    assert _frames(Storage(store)) == before
    with pytest.raises(FileNotFoundError, match="no-such-folder: no such directory"):  # F12
        ingest_flow(
            [str(folder / "recordings")],
            storage=store,
            annotations=str(tmp_path / "no-such-folder"),
        )
    assert _frames(Storage(store)) == before


# --------------------------------------------------------------------------- F12


def test_a_missing_annotations_folder_is_an_error_before_anything_is_written(
    trip, tmp_path, capsys
):
    folder, rec = trip
    store = tmp_path / "st"
    assert (
        _ingest(
            capsys, str(rec), "--annotations", str(folder / "annotations"), "--storage", str(store)
        )[0]
        == 0
    )
    before = snapshot(store)
    missing = tmp_path / "no_such_dir"
    rc, _, err = _ingest(capsys, str(rec), "--annotations", str(missing), "--storage", str(store))
    assert rc == 2 and f"--annotations {missing}: no such directory" in " ".join(err.split())
    a_file = tmp_path / "labels.txt"
    a_file.write_text("not a folder")
    rc, _, err = _ingest(capsys, str(rec), "--annotations", str(a_file), "--storage", str(store))
    assert rc == 2 and "not a directory" in err
    assert snapshot(store) == before  # before: rc 0, "0 failed", every label replaced by none
    with pytest.raises(FileNotFoundError, match="no such directory"):
        ingest_paths([rec], Storage(store), IngestOptions(annotations=str(missing)))
    with pytest.raises(FileNotFoundError):
        ingest_recording(rec, Storage(store), IngestOptions(annotations=str(missing)))
    assert snapshot(store) == before
    record("annotations-folder-missing", outcome="error")


# --------------------------------------------------------------------------- F13


def test_masks_that_match_no_frame_are_reported(trip, tmp_path, capsys):
    folder, rec = trip
    masks = sorted((folder / "annotations" / rec.stem).glob("*.png"))
    # A: stamps 1 us off (an annotation tool that rounds)
    off = tmp_path / "ann_off" / rec.stem
    off.mkdir(parents=True)
    for m in masks:
        shutil.copy(m, off / f"{int(m.stem) + 1000}.png")
    rc, said, err = _ingest(
        capsys, str(rec), "--annotations", str(off.parent), "--storage", str(tmp_path / "a")
    )
    [s] = said["recordings"]
    assert (s["labelled"], s["annotations_unmatched"]) == (0, 3)
    assert s["annotations_unmatched_files"] == sorted(str(p) for p in off.glob("*.png"))
    text = " ".join(err.split())
    assert (
        "3 annotation mask(s) match no frame" in text and str(sorted(off.glob("*.png"))[0]) in text
    )

    # B: a typo in the folder name: a folder no recording (ingested now or before) has
    typo = tmp_path / "ann_typo" / rec.stem[:-1]
    shutil.copytree(folder / "annotations" / rec.stem, typo)
    rc, said, err = _ingest(
        capsys, str(rec), "--annotations", str(typo.parent), "--storage", str(tmp_path / "b")
    )
    assert said["annotation_folders_unmatched"] == [str(typo)]
    assert "1 annotation folder(s) match no recording" in err and typo.name in err
    # the recording's own folder beside it labels it; the typo is still reported
    shutil.copytree(folder / "annotations" / rec.stem, typo.parent / rec.stem)
    rc, said, _ = _ingest(
        capsys, str(rec), "--annotations", str(typo.parent), "--storage", str(tmp_path / "b")
    )
    assert said["annotation_folders_unmatched"] == [str(typo)]
    assert said["recordings"][0]["labelled"] == 3

    # C: masks copied from macOS: the folder's name in NFD, the recording's in NFC
    nfc_name = unicodedata.normalize("NFC", "café_r00")
    nfd_name = unicodedata.normalize("NFD", nfc_name)
    assert nfc_name != nfd_name
    uni = tmp_path / "uni"
    uni.mkdir()
    shutil.copy(rec, uni / f"{nfc_name}.mcap")
    shutil.copytree(folder / "annotations" / rec.stem, tmp_path / "ann_uni" / nfd_name)
    rc, said, _ = _ingest(
        capsys,
        str(uni),
        "--annotations",
        str(tmp_path / "ann_uni"),
        "--storage",
        str(tmp_path / "c"),
    )
    assert rc == 0
    [s] = said["recordings"]
    assert (s["recording"], s["labelled"], s["annotations_unmatched"]) == (nfc_name, 3, 0)
    assert said["annotation_folders_unmatched"] == []
    record("annotations-unmatched", outcome="ok")


def test_the_ingest_flow_warns_of_unmatched_masks(trip, tmp_path, prefect_harness, monkeypatch):
    import logging

    import peduncle_flows.ingest as flow_module
    from peduncle_flows.ingest import ingest_flow

    # the records caught on the logger itself: caplog's handler sits on the root logger, which
    # Prefect's logging set-up replaces when this test is the first in its process to run a flow
    logger = logging.getLogger("test-reingest-flow")
    caught: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = caught.append
    monkeypatch.setattr(logger, "handlers", [handler])
    monkeypatch.setattr(flow_module, "get_run_logger", lambda: logger)
    folder, rec = trip
    off = tmp_path / "ann_off" / rec.stem
    off.mkdir(parents=True)
    for m in (folder / "annotations" / rec.stem).glob("*.png"):
        shutil.copy(m, off / f"{int(m.stem) + 1000}.png")
    shutil.copytree(off, tmp_path / "ann_off" / "typo_r0")
    [s] = ingest_flow([str(rec)], storage=str(tmp_path / "st"), annotations=str(off.parent))
    assert s["annotations_unmatched"] == 3
    text = " ".join(r.getMessage() for r in caught)
    assert "3 annotation mask(s) match no frame" in text
    assert "1 annotation folder(s) match no recording" in text and "typo_r0" in text


# --------------------------------------------------------------------------- F1


def test_a_reexported_recording_replaces_the_earlier_bytes(trip, tmp_path, capsys):
    folder, rec = trip
    store = str(tmp_path / "st")
    ann = str(folder / "annotations")
    assert _ingest(capsys, str(rec), "--annotations", ann, "--storage", store)[0] == 0
    before = _frames(Storage(store))
    again = reexport(rec, tmp_path / "reexp" / rec.name)  # LZ4 instead of zstd chunks

    rc, said, err = _ingest(capsys, str(again.parent), "--annotations", ann, "--storage", store)
    assert rc == 0
    [s] = said["recordings"]
    assert s["replaced"] == [before[0]["recording_sha256"]]
    assert f"replaces the earlier bytes of {rec.stem}" in " ".join(err.split())
    after = _frames(Storage(store))
    # before: every stamp twice (two recording_sha256), build made twice the RoIs
    assert [r["stamp_ns"] for r in after] == [r["stamp_ns"] for r in before]
    assert {r["recording_sha256"] for r in after} == {file_sha256(again)}
    assert [r["labels"] for r in after] == [r["labels"] for r in before]
    assert Storage(store).keys(FRAMES) == [file_sha256(again)]

    # back to the first bytes, without annotations: the same frames, so the labels stay
    rc, said, _ = _ingest(capsys, str(rec), "--storage", store)
    [s] = said["recordings"]
    assert (s["replaced"], s["labels_kept"], s["labels_dropped"]) == ([file_sha256(again)], 3, 0)
    assert [r["labels"] for r in _frames(Storage(store))] == [r["labels"] for r in before]

    # another recording under the name (other frames): it replaces, its frames are unlabelled
    # and the summary says the labelled frames went
    meta = {"cultivar": "ducati", "site": "cleveland", "trip": _trip_of(store)}
    other = F.write(tmp_path / "other" / rec.name, F.make_frames(2, seed=9), F.Spec(metadata=meta))
    rc, said, err = _ingest(capsys, str(other), "--storage", store)
    [s] = said["recordings"]
    assert rc == 0 and s["replaced"] == [file_sha256(rec)] and s["labels_dropped"] == 3
    assert "3 labelled frame(s) of the replaced bytes" in " ".join(err.split())
    assert len(_frames(Storage(store))) == 2
    record("reexport-replaces", outcome="ok")


def _detected(capsys, folder: Path, rec: Path, store: str) -> None:
    """The recording ingested with its annotations, built (no features), a colour-only model
    trained on it and detected."""
    argv = [str(rec), "--annotations", str(folder / "annotations"), "--storage", store]
    assert _ingest(capsys, *argv)[0] == 0
    truth = str(folder / "ground_truth")
    assert main(["build", "--fruit-labels", truth, "--no-features", "--storage", store]) == 0
    assert main(["train", "--model", "colour-only", "--storage", store]) == 0
    assert main(["detect", "--model", "colour-only-all", "--no-export", "--storage", store]) == 0


def _trip_of(store: str) -> str:
    return Storage(store).read(FRAMES, columns=["trip"]).column("trip")[0].as_py()


def test_a_damaged_copy_never_replaces_the_earlier_bytes(tmp_path):
    frames = F.make_frames(6, seed=21)
    first = DM.write_ros2(tmp_path / "a" / "run.mcap", DM.ros2_messages(frames), DM.META)
    store = tmp_path / "st"
    storage = Storage(str(store))
    assert ingest_recording(first, storage).frames == 6
    # a copy cut short mid-file under the same name (a USB stick pulled out): it recovers the
    # frames before the cut; replacing the complete part with it would lose the rest
    copy = DM.write_ros2(
        tmp_path / "b" / "run.mcap", DM.ros2_messages(frames), DM.META, chunk_size=2048
    )
    lay = DM.layout(copy)
    start, end = lay.chunks[len(lay.chunks) // 2]
    copy.write_bytes(copy.read_bytes()[: (start + end) // 2])
    before = snapshot(store / "datasets" / "frames")
    with pytest.raises(RecordingError, match="do not replace them, the earlier part is kept"):
        ingest_recording(copy, storage)
    assert snapshot(store / "datasets" / "frames") == before and not leftovers(store)
    [failed] = [e for e in _errors(storage) if e["level"] == "recording"]
    assert failed["recording_sha256"] == file_sha256(copy) and str(copy) in failed["reason"]
    # --strict: a problem, nothing written at all
    strict = snapshot(store)
    with pytest.raises(RecordingError, match="--strict"):
        ingest_recording(copy, storage, IngestOptions(strict=True))
    assert snapshot(store) == strict
    # a sound copy does replace it (and the failure of the damaged one goes: F29)
    sound = DM.write_ros2(
        tmp_path / "c" / "run.mcap", DM.ros2_messages(frames), DM.META, chunk_size=2048
    )
    s = ingest_recording(sound, storage, IngestOptions(strict=True))
    assert s.replaced == [file_sha256(first)] and storage.keys(FRAMES) == [file_sha256(sound)]
    assert _errors(storage) == []
    record("damaged-copy-keeps-earlier", outcome="ok")


# --------------------------------------------------------------------------- F26, F25


def test_label_problems_are_reported_and_exit_1_and_a_fifo_mask_does_not_hang(tmp_path):
    frames = F.make_frames(4)
    rec = F.write(tmp_path / "in" / "rec.mcap", frames)
    ann = tmp_path / "ann" / "rec"
    ann.mkdir(parents=True)
    good, fifo, dangling, folder = (ann / f"{f.stamp_ns}.png" for f in frames)
    import cv2

    cv2.imwrite(str(good), np.full((24, 32), 2, np.uint8))
    os.mkfifo(fifo)  # before: blocked for good, waiting for a writer
    dangling.symlink_to(tmp_path / "gone.png")
    folder.mkdir()
    store = tmp_path / "st"
    cmd = [
        sys.executable,
        "-m",
        "peduncle.cli",
        "--json",
        "ingest",
        str(rec),
        "--annotations",
        str(ann.parent),
        "--storage",
        str(store),
    ]
    env = {**os.environ, "COLUMNS": "200"}
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
    except subprocess.TimeoutExpired:
        pytest.fail("ingest hangs on a FIFO mask")
    assert p.returncode == 1, p.stderr  # before: 0, and nothing said
    [s] = json.loads(p.stdout)["recordings"]
    assert (s["frames"], s["labelled"], s["label_problems"]) == (4, 1, 3)
    err = " ".join(p.stderr.split())
    assert "3 label problem(s)" in err
    assert f"annotation {fifo} is not a regular file" in err
    reasons = {e["stamp_ns"]: e["reason"] for e in _errors(Storage(str(store)))}
    assert "not a regular file" in reasons[frames[1].stamp_ns]
    assert "not a regular file" in reasons[frames[3].stamp_ns]
    assert "No such file" in reasons[frames[2].stamp_ns]
    record("label-problems-exit-1", outcome="ok")


# --------------------------------------------------------------------------- F29


def test_a_fixed_recording_drops_its_failure_rows(tmp_path):
    frames = F.make_frames(2, seed=3)
    msgs = DM.ros2_messages(frames)
    no_calibration = [m for m in msgs if m.topic != F.INFO]
    storage = Storage(str(tmp_path / "st"))
    # a broken copy under the recording's name, in another folder: its metadata is readable
    broken = DM.write_ros2(tmp_path / "inbox" / "run.mcap", no_calibration, DM.META)
    with pytest.raises(RecordingError, match="calibration"):
        ingest_recording(broken, storage)
    # the same name in another trip failed too: not the same recording, its row stays
    elsewhere = DM.write_ros2(
        tmp_path / "t2" / "run.mcap", no_calibration, {**DM.META, "trip": "t2"}
    )
    with pytest.raises(RecordingError):
        ingest_recording(elsewhere, storage)
    # a file that is no recording at all (no cultivar, no trip known) at the path that is fixed
    unread = tmp_path / "fixed" / "other.mcap"
    unread.parent.mkdir()
    unread.write_bytes(b"not an mcap file yet")
    with pytest.raises(RecordingError):
        ingest_recording(unread, storage)
    assert {e["recording_sha256"] for e in _errors(storage)} == {
        file_sha256(broken),
        file_sha256(elsewhere),
        file_sha256(unread),
    }
    good = DM.write_ros2(tmp_path / "good" / "run.mcap", msgs, DM.META)
    assert ingest_recording(good, storage).ok
    # before: the failure of the broken bytes stayed for good beside the recording's frames
    assert {e["recording_sha256"] for e in _errors(storage)} == {
        file_sha256(elsewhere),
        file_sha256(unread),
    }
    DM.write_ros2(unread, DM.ros2_messages(F.make_frames(2, seed=4)), DM.META)
    assert ingest_recording(unread, storage).ok
    assert {e["recording_sha256"] for e in _errors(storage)} == {file_sha256(elsewhere)}
    record("fixed-recording-drops-failures", outcome="ok")


def test_a_mask_that_does_not_read_keeps_the_stored_label(trip, tmp_path, capsys):
    """Sweep 3, G9: a re-ingest with the annotation folder whose masks had since been damaged
    (truncated in a copy) stored those frames unlabelled: good labels lost, and the summary said
    only "label problems"."""
    folder, rec = trip
    store = str(tmp_path / "st")
    ann = tmp_path / "ann"
    shutil.copytree(folder / "annotations", ann)
    args = [str(rec), "--annotations", str(ann), "--storage", store]
    assert _ingest(capsys, *args)[0] == 0
    before = _frames(Storage(store))
    masks = sorted((ann / rec.stem).glob("*.png"))
    masks[0].write_bytes(masks[0].read_bytes()[:40])  # damaged
    rc, said, err = _ingest(capsys, *args)
    assert rc == 1  # a label problem: said, and exit 1 as before
    [s] = said["recordings"]
    assert (s["labelled"], s["labels_kept"], s["label_problems"]) == (3, 1, 1)
    assert _frames(Storage(store)) == before  # before: that frame's label was gone
    assert "kept the labels of 1 frame(s) already stored (their masks" in " ".join(err.split())
    masks[1].unlink()  # a mask removed is still a label removed
    assert _ingest(capsys, *args)[1]["recordings"][0]["labelled"] == 2
    record("bad-mask-keeps-stored-label", outcome="ok")


def test_detections_of_replaced_bytes_go_with_them(trip, tmp_path, capsys):
    """Sweep 4, H3: a re-exported recording replaced the frames, build removed the old rois and
    points, but the old bytes' detections stayed for good: evaluate counted their frames twice
    and the Foxglove export showed 6 frames of a 3-frame recording."""
    from peduncle.datasets import DETECTIONS

    folder, rec = trip
    store = str(tmp_path / "st")
    fast = ["--set", "evaluation.split=all"]
    _detected(capsys, folder, rec, store)
    old = file_sha256(rec)
    again = reexport(rec, tmp_path / "reexp" / rec.name)
    capsys.readouterr()
    assert _ingest(capsys, str(again), "--storage", store)[0] == 0  # replaces the earlier bytes
    # before the build, evaluate does not count the old bytes' detections
    capsys.readouterr()
    assert main([*fast, "evaluate", "--storage", store]) in (0, 3)
    assert "whose frames are no longer stored" in " ".join(capsys.readouterr().err.split())
    # sweep 6, L8: a build of one trip (or cultivar) left the old bytes' rois and points (the
    # next training learnt the recording twice) while `trips` called the build done
    from peduncle import catalog

    (t,) = catalog.trips(Storage(store))
    assert t.build["state"] == "stale" and t.build["left_behind"] == 1  # the old bytes' parts
    trip_name = _trip_of(store)
    assert main(["build", "--trip", trip_name, "--no-features", "--storage", store]) == 0
    for name in ("rois", "points", DETECTIONS):
        shas = Storage(store).read(name, columns=["recording_sha256"]).column(0).to_pylist()
        assert old not in shas, name  # before: the old bytes' parts stayed beside the new ones
    (t,) = catalog.trips(Storage(store))
    assert t.build["state"] == "done" and t.build["left_behind"] == 0
    assert main(["detect", "--model", "colour-only-all", "--storage", store]) == 0
    stamps = Storage(store).read(DETECTIONS, columns=["stamp_ns"]).column(0).to_pylist()
    assert len(stamps) == len(Storage(store).read("rois", columns=["stamp_ns"]))
    assert "(3 frames;" in " ".join(capsys.readouterr().out.split())
    record("replaced-bytes-detections-removed", outcome="ok")


def test_detections_of_a_recording_moved_to_another_trip_go_with_it(trip, tmp_path, capsys):
    """Sweep 7, N1: a recording re-ingested under another trip left a model's detections (one
    not run again there) in the old trip: its figures and export counted the moved frames."""
    from peduncle import catalog
    from peduncle.datasets import DETECTIONS

    folder, rec = trip
    store = str(tmp_path / "st")
    _detected(capsys, folder, rec, store)
    old_trip = _trip_of(store)
    capsys.readouterr()
    assert _ingest(capsys, str(rec), "--trip", "moved", "--storage", store)[0] == 0
    assert main(["build", "--trip", "moved", "--no-features", "--storage", store]) == 0
    trips = {r["trip"] for r in Storage(store).read(DETECTIONS, columns=["trip"]).to_pylist()}
    assert old_trip not in trips  # before: its detections stayed there, counted in its figures
    (t,) = catalog.trips(Storage(store), trip="moved", quick=True)
    assert t.models["colour-only-all"]["detections"]["state"] == catalog.MISSING
    record("moved-recording-detections-removed", outcome="ok")


def with_second_calibration(src: Path, dst: Path, topic: str, scale: float) -> Path:
    """`src` with every colour camera_info message also on `topic`, its focal lengths times
    `scale` (a camera driver that publishes the depth camera's calibration too)."""
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer as Ros2Writer

    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        w, schemas = Ros2Writer(out), {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            if schema.name not in schemas:
                schemas[schema.name] = w.register_msgdef(schema.name, schema.data.decode())
            times = {"log_time": message.log_time, "publish_time": message.publish_time}
            w.write_message(channel.topic, schemas[schema.name], decoded, **times)
            if channel.topic == F.INFO:
                k = list(decoded.k)
                k[0], k[4] = k[0] * scale, k[4] * scale
                decoded.k = k
                w.write_message(topic, schemas[schema.name], decoded, **times)
        w.finish()
    return dst


def test_the_same_file_ingested_with_another_calibration_is_rebuilt(trip, tmp_path, capsys):
    """Sweep 8, P2: the same bytes ingested again with `ingest.info_topic` (or `depth_topic`)
    naming another topic changed the frames (fx 615 -> 922.5), but build said "up to date"
    (its check knew the recording's bytes, not what was read of them): the points kept the old
    geometry and detect scored them."""
    folder, rec = trip
    store = str(tmp_path / "st")
    cal = with_second_calibration(
        rec, tmp_path / "cal" / rec.name, "/camera/depth/camera_info", 1.5
    )
    argv = [str(cal), "--annotations", str(folder / "annotations"), "--storage", store]
    argv += ["--cultivar", "ducati", "--trip", "t"]  # the copy has no field-trip metadata
    assert _ingest(capsys, *argv)[0] == 0
    build = ["build", "--no-features", "--storage", store]
    assert main([*build, "--fruit-labels", str(folder / "ground_truth")]) == 0

    def first_x() -> float:  # of a RoI's first point (xyz: x, y, z of each point in turn)
        rows = Storage(store).read("points", columns=["stamp_ns", "pepper_index", "xyz"])
        return min(rows.to_pylist(), key=lambda r: (r["stamp_ns"], r["pepper_index"]))["xyz"][0]

    before = first_x()
    other = ["--set", "ingest.info_topic=/camera/depth/camera_info"]
    assert main([*other, "ingest", *argv]) == 0
    fx = {r["fx"] for r in Storage(store).read(FRAMES, columns=["fx"]).to_pylist()}
    assert len(fx) == 1 and fx.pop() > 900  # the other calibration was read
    capsys.readouterr()
    assert main(["--json", *build]) == 0
    assert json.loads(capsys.readouterr().out)["parts_built"] == 1  # before: 0, "1 up to date"
    assert abs(first_x()) < abs(before) * 0.8  # back-projected with the longer focal length
    record("same-file-other-calibration-rebuilt", outcome="ok")


def test_evaluate_says_when_the_trip_was_relabelled_since_its_build(trip, tmp_path, capsys):
    """Sweep 10: masks corrected and re-ingested without a build: detect said "up to date",
    evaluate gave the old labels' figures without a word (`trips` alone said build stale)."""
    folder, rec = trip
    store = str(tmp_path / "st")
    _detected(capsys, folder, rec, store)
    fewer = tmp_path / "fewer"
    shutil.copytree(folder / "annotations", fewer)
    sorted(fewer.rglob("*.png"))[0].unlink()  # one frame's labels removed
    capsys.readouterr()
    assert _ingest(capsys, str(rec), "--annotations", str(fewer), "--storage", store)[0] == 0
    assert main(["--set", "evaluation.split=all", "evaluate", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "its build is stale (1 recording(s) of 1 changed since their RoIs were built" in said
    record("relabelled-since-build-said", outcome="ok")


def test_report_says_its_figures_are_stale(trip, tmp_path, capsys):
    """Sweep 11: relabelled and re-ingested without a build, `report` wrote the old figures
    with only "wrote ..." (the page said nothing, `trips` said stale)."""
    import json

    folder, rec = trip
    store = str(tmp_path / "st")
    _detected(capsys, folder, rec, store)
    everything = ["--set", "evaluation.split=all"]
    assert main([*everything, "evaluate", "--storage", store]) == 0
    t = _trip_of(store)
    capsys.readouterr()
    assert main([*everything, "report", "--trip", t, "--storage", store]) == 0
    assert "stale" not in capsys.readouterr().err  # figures of the data as it is: no word
    fewer = tmp_path / "fewer"
    shutil.copytree(folder / "annotations", fewer)
    sorted(fewer.rglob("*.png"))[0].unlink()
    assert _ingest(capsys, str(rec), "--annotations", str(fewer), "--storage", store)[0] == 0
    assert main([*everything, "evaluate", "--storage", store]) == 0
    capsys.readouterr()
    assert main([*everything, "report", "--trip", t, "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert f"These figures are stale: trip {t}'s build is stale (1 of 1 recording(s)" in said
    summary = json.loads((Path(store) / "reports" / t / "summary.json").read_text())
    assert summary["stale"] and "build is stale" in summary["stale"][0]
    page = (Path(store) / "reports" / t / "all.html").read_text()
    assert "These figures are stale" in page
