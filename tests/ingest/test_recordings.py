"""Ingest of recordings end to end: re-ingest, bad inputs, strictness, the command line, storage."""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
import pytest

from peduncle.cli import main
from peduncle.ingest.recordings import IngestOptions, ingest_paths, ingest_recording
from peduncle.recording.reader import RecordingError
from peduncle.storage import Storage
from tests.recording import factory as F

from .helpers import ingest_errors


def test_reingest_gives_identical_rows_never_duplicates(tmp_path, storage):
    path = F.write(tmp_path / "rec.mcap", F.make_frames(3))
    ingest_recording(path, storage)
    first = storage.read("frames")
    ingest_recording(path, storage)
    again = storage.read("frames")
    assert again.num_rows == 3 and again.equals(first)
    assert len(list((tmp_path / "storage").rglob("*.parquet"))) == 1
    # a cultivar override moves the recording's rows: still no duplicates anywhere
    ingest_recording(path, storage, IngestOptions(cultivar="mercuno"))
    moved = storage.read("frames")
    assert moved.num_rows == 3 and set(moved.column("cultivar").to_pylist()) == {"mercuno"}
    assert not any((tmp_path / "storage").rglob("cultivar=ducati/*/*.parquet"))


def test_not_mcap_is_an_error_row_and_others_go_on(tmp_path, storage):
    good = F.write(tmp_path / "in" / "good.mcap", F.make_frames(2))
    bad = tmp_path / "in" / "bad.mcap"
    bad.write_bytes(b"this is not a recording")
    summaries = ingest_paths([tmp_path / "in"], storage)
    by = {s.recording: s for s in summaries}
    assert by["good"].ok and by["good"].frames == 2
    assert not by["bad"].ok and "bad.mcap: not an MCAP file" in by["bad"].error
    errs = ingest_errors(storage)
    assert [(e["recording"], e["level"]) for e in errs] == [("bad", "recording")]
    assert good.exists()


def test_truncated_recording_keeps_frames_before_the_damage(tmp_path, storage):
    path = F.write(tmp_path / "t.mcap", F.make_frames(12), F.Spec(chunk_size=8192))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.55)])
    s = ingest_recording(path, storage)
    assert s.ok and 0 < s.frames < 12 and s.damage and "truncated" in s.damage
    assert s.messages_lost is None
    errs = ingest_errors(storage)
    assert any(e["level"] == "damage" and "damaged at byte" in e["reason"] for e in errs)
    with pytest.raises(RecordingError, match="--strict.*damaged at byte"):
        ingest_recording(path, storage, IngestOptions(strict=True))


def test_broken_frames_are_skipped_and_recorded(tmp_path, storage):
    frames = F.make_frames(4)
    path = F.write(tmp_path / "b.mcap", frames)
    # write a copy where one depth image has the wrong size and one colour has a bad encoding
    from mcap_ros2.writer import Writer

    from peduncle.recording.msgdefs import MSGDEFS

    out = tmp_path / "broken.mcap"
    with open(out, "wb") as fh:
        w = Writer(fh)
        s = {k: w.register_msgdef(k, v) for k, v in MSGDEFS.items()}
        w.add_metadata("field_trip", {"cultivar": "ducati", "trip": "t1"})
        for i, f in enumerate(frames):
            h, wd = f.colour.shape[:2]
            hdr = {
                "stamp": {"sec": f.stamp_ns // 10**9, "nanosec": f.stamp_ns % 10**9},
                "frame_id": "c",
            }
            dhdr = {
                "stamp": {"sec": f.depth_stamp_ns // 10**9, "nanosec": f.depth_stamp_ns % 10**9},
                "frame_id": "c",
            }
            cdata, cstep = F.colour_payload(f.colour, "rgb8")
            enc = "yuv422" if i == 1 else "rgb8"
            if i == 2:
                cdata = cdata[:-5]  # size does not match 32x24 rgb8
            w.write_message(
                F.COLOUR,
                s["sensor_msgs/msg/Image"],
                {
                    "header": hdr,
                    "height": h,
                    "width": wd,
                    "encoding": enc,
                    "is_bigendian": 0,
                    "step": cstep,
                    "data": cdata,
                },
                f.stamp_ns,
            )
            dw = 16 if i == 3 else wd  # depth of another size than colour
            dmm = np.ascontiguousarray(f.depth_mm[:, :dw])
            w.write_message(
                F.DEPTH,
                s["sensor_msgs/msg/Image"],
                {
                    "header": dhdr,
                    "height": h,
                    "width": dw,
                    "encoding": "16UC1",
                    "is_bigendian": 0,
                    "step": dw * 2,
                    "data": dmm.astype("<u2").tobytes(),
                },
                f.depth_stamp_ns,
            )
            w.write_message(
                F.INFO,
                s["sensor_msgs/msg/CameraInfo"],
                {
                    "header": hdr,
                    "height": h,
                    "width": wd,
                    "distortion_model": "",
                    "d": [],
                    "k": [30.0, 0, 16, 0, 30.0, 12, 0, 0, 1],
                    "r": [0.0] * 9,
                    "p": [0.0] * 12,
                    "binning_x": 0,
                    "binning_y": 0,
                    "roi": {
                        "x_offset": 0,
                        "y_offset": 0,
                        "height": 0,
                        "width": 0,
                        "do_rectify": False,
                    },
                },
                f.stamp_ns,
            )
        w.finish()
    s = ingest_recording(out, storage)
    assert s.frames == 1 and s.errors == 3, s
    reasons = sorted(e["reason"] for e in ingest_errors(storage))
    assert any("unknown colour encoding 'yuv422'" in r for r in reasons)
    assert any("image size mismatch" in r for r in reasons)
    assert any("colour is 32x24 but depth is 16x24" in r for r in reasons)
    stamps = {e["stamp_ns"] for e in ingest_errors(storage)}
    assert frames[3].stamp_ns in stamps and frames[2].stamp_ns in stamps
    assert all(e["file"] == str(out) for e in ingest_errors(storage))
    # strict: any problem fails the recording and writes nothing
    strict_storage = Storage(str(tmp_path / "strict"))
    with pytest.raises(RecordingError, match="--strict: 3 problem"):
        ingest_recording(out, strict_storage, IngestOptions(strict=True))
    assert strict_storage.read("frames").num_rows == 0
    assert strict_storage.read("ingest_errors").num_rows == 0
    # a clean re-ingest of a recording removes its stale error rows
    ingest_recording(path, storage)
    assert {e["recording"] for e in ingest_errors(storage)} == {"broken"}


def test_every_frame_broken_is_a_failed_recording(tmp_path, storage, monkeypatch):
    monkeypatch.setattr(F, "compressed_payload", lambda rgb, fmt: b"\xff\xd8\xff not a jpeg")
    path = F.write(tmp_path / "garbage.mcap", F.make_frames(2), F.Spec(colour="jpeg"))
    with pytest.raises(RecordingError, match="garbage.mcap: no frame could be ingested"):
        ingest_recording(path, storage)
    reasons = [e["reason"] for e in ingest_errors(storage)]
    assert sum("does not decode" in r for r in reasons) == 2
    assert storage.read("frames").num_rows == 0


def test_cli_ingest_summary_and_exit_code(tmp_path, capsys):
    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2))
    (tmp_path / "in" / "b.mcap").write_bytes(b"nope")
    store = str(tmp_path / "st")
    rc = main(["ingest", str(tmp_path / "in"), "--storage", store, "--site", "cleveland"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "2 recording(s), 1 failed: 2 frames written, 2 paired" in captured.out  # the result
    assert "b.mcap: not an MCAP file" in captured.err  # a problem
    rows = Storage(store).read("frames")
    assert set(rows.column("site").to_pylist()) == {"cleveland"}
    assert main(["ingest", str(tmp_path / "in" / "a.mcap"), "--storage", store]) == 0
    assert main(["ingest", str(tmp_path / "missing"), "--storage", store]) == 2


def test_storage_from_environment_and_duckdb_reads_it(tmp_path, monkeypatch):
    duckdb = pytest.importorskip("duckdb")
    monkeypatch.setenv("PEDUNCLE_STORAGE", str(tmp_path / "env-store"))
    path = F.write(tmp_path / "rec.mcap", F.make_frames(3))
    ingest_recording(path, Storage())
    glob = str(tmp_path / "env-store" / "datasets" / "frames" / "**" / "*.parquet")
    con = duckdb.connect()
    got = con.execute(
        f"select cultivar, trip, count(*), min(width) from read_parquet('{glob}', "
        "hive_partitioning=true) group by all"
    ).fetchall()
    assert got == [("ducati", "t1", 3, 32)]


def test_rate_of_a_realistic_frame(tmp_path, storage):
    """Not the benchmark: a sanity check that one 640x480 frame stays well under 100 ms."""
    frames = F.make_frames(3, width=640, height=480)
    path = F.write(tmp_path / "big.mcap", frames, F.Spec(chunk_size=1 << 20))
    s = ingest_recording(path, storage)
    assert s.frames == 3 and s.seconds < 3.0
    assert pc.sum(storage.read("frames").column("width")).as_py() == 1920


def test_masks_of_frames_skipped_as_damaged_are_said_naming_mask_and_frame(
    tmp_path, storage, capsys
):
    """Sweep 10, R9: the mask of a frame skipped as damaged was called one that "matches no
    frame" (walk 1's skips) or not mentioned at all; it is said, naming the mask and frame."""
    import json

    import cv2

    from peduncle.ingest.problems import Problem
    from peduncle.ingest.recordings import skipped_masks
    from tests.reliability import damage as DM

    frames = F.make_frames(4, seed=7)
    msgs = DM.ros2_messages(frames)
    colour = [m for m in msgs if m.topic == F.COLOUR]
    depth = [m for m in msgs if m.topic == F.DEPTH]
    colour[1].fields["data"] = colour[1].fields["data"][:-7]  # frame 1's colour
    depth[2].fields["data"] = depth[2].fields["data"][:100]  # frame 2's depth (its own stamp)
    DM.write_ros2(tmp_path / "recs" / "run1.mcap", msgs, DM.META)
    folder = tmp_path / "ann" / "run1"
    folder.mkdir(parents=True)
    for f in frames:
        cv2.imwrite(str(folder / f"{f.stamp_ns}.png"), np.zeros((24, 32), np.uint8))
    stray = folder / f"{frames[3].stamp_ns + 10**9}.png"
    stray.write_bytes((folder / f"{frames[0].stamp_ns}.png").read_bytes())
    argv = ["--json", "ingest", str(tmp_path / "recs"), "--annotations", str(tmp_path / "ann")]
    rc = main([*argv, "--storage", storage.root])
    out = capsys.readouterr()
    [s] = json.loads(out.out)["recordings"]
    skipped = [str(folder / f"{frames[i].stamp_ns}.png") for i in (1, 2)]
    assert rc == 0 and (s["frames"], s["labelled"]) == (2, 2)
    assert (s["annotations_skipped"], s["annotations_skipped_files"]) == (2, skipped)
    # the mask at a stamp no frame has is still one that matches no frame
    assert s["annotations_unmatched"] == 1 and skipped[0] not in s["annotations_unmatched_files"]
    err = " ".join(out.err.split())
    assert "2 annotation mask(s) not used: their frames were skipped as damaged" in err, err
    assert f"{skipped[0]} (frame {frames[1].stamp_ns})" in err and "run1.mcap" in err
    # a frame skipped after walk 1 (its encoding failed) is found by its colour stamp
    problems = [Problem("frame", "does not encode", F.COLOUR, 5), Problem("labels", "x", None, 9)]
    masks = {5: "a/5.png", 9: "a/9.png", 7: "a/7.png"}
    assert skipped_masks(masks, {7}, problems, 1) == {"a/5.png"}


def test_a_move_or_rename_is_said_as_one_recording():
    from peduncle.ingest.recordings import moved_note

    note = moved_note(("ducati", "t1", "r"), ("ducati", "t2", "r"))
    assert note.startswith("moved from ducati/t1 to ducati/t2 (the same bytes are one recording")
    # sweep 22, D5: "renamed from récolte1 to récolte1", the two forms looking alike
    note = moved_note(("ducati", "t1", "re\u0301colte1"), ("ducati", "t1", "r\u00e9colte1"))
    assert note.startswith(
        "renamed from re\u0301colte1 to r\u00e9colte1 (one name in another Unicode form: NFC now)"
    )
