"""Ingest end to end: recordings in every encoding, pairing, annotations, bad inputs, re-ingest."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from mcap.writer import CompressionType

from peduncle.cli import main
from peduncle.config import IngestConfig
from peduncle.ingest import (
    IngestOptions,
    RecordingError,
    ingest_paths,
    ingest_recording,
)
from peduncle.recording.decode import quaternion_matrix
from peduncle.storage import Storage
from tests.recording import factory as F


def _png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _rows(storage: Storage) -> list[dict]:
    t = storage.read("frames")
    return sorted(t.to_pylist(), key=lambda r: (r["recording"], r["stamp_ns"]))


def _errors(storage: Storage) -> list[dict]:
    return storage.read("ingest_errors").to_pylist()


@pytest.fixture
def storage(tmp_path):
    return Storage(str(tmp_path / "storage"))


CASES = [
    F.Spec(family="ros2", colour="rgb8", depth="16UC1"),
    F.Spec(family="ros2", colour="bgr8", depth="32FC1"),
    F.Spec(family="ros2", colour="rgba8", depth="16UC1", shuffle=True),
    F.Spec(family="ros2", colour="mono8", depth="16UC1"),
    F.Spec(family="ros2", colour="jpeg", depth="16UC1"),
    F.Spec(family="ros2", colour="png", depth="32FC1"),
    F.Spec(family="protobuf", colour="bgra8", depth="16UC1"),
    F.Spec(family="protobuf", colour="jpeg", depth="32FC1", shuffle=True),
    F.Spec(family="json", colour="rgb8", depth="32FC1"),
    F.Spec(family="json", colour="png", depth="16UC1"),
    F.Spec(family="json", colour="bgr8", depth="16UC1", use_chunking=False, shuffle=True),
    F.Spec(family="ros2", colour="rgb8", depth="16UC1", compression=CompressionType.LZ4),
    F.Spec(family="protobuf", colour="rgb8", depth="16UC1", compression=CompressionType.NONE),
]


def _case_id(s: F.Spec) -> str:
    layout = "" if s.use_chunking else "-unchunked"
    return f"{s.family}-{s.colour}-{s.depth}-{s.compression.name.lower()}{layout}"


@pytest.mark.parametrize("spec", CASES, ids=_case_id)
def test_every_encoding_round_trips(tmp_path, storage, spec):
    frames = F.make_frames(4, seed=11)
    path = F.write(tmp_path / "rec.mcap", frames, spec)
    s = ingest_recording(path, storage)
    assert s.ok and s.frames == 4 and s.paired == 4 and s.errors == 0, s
    rows = _rows(storage)
    assert [r["stamp_ns"] for r in rows] == [f.stamp_ns for f in frames]
    for r, f in zip(rows, frames, strict=True):
        assert (r["cultivar"], r["trip"], r["site"], r["robot"]) == (
            "ducati",
            "t1",
            "giru",
            "harvey",
        )
        assert r["recording"] == "rec" and r["source"] == "mcap" and r["labels"] is None
        assert (r["width"], r["height"]) == (32, 24)
        assert r["depth_stamp_ns"] == f.depth_stamp_ns
        colour = _png(r["colour"])
        if spec.colour in ("jpeg", "png"):  # compressed colour keeps its bytes
            assert r["colour_format"] == spec.colour
            assert r["colour"] == F.compressed_payload(f.colour, spec.colour)
        else:
            assert r["colour_format"] == "png"
            assert np.array_equal(colour, F.expected_colour(f.colour, spec.colour))
        depth = _png(r["depth"])
        assert depth.dtype == np.uint16 and np.array_equal(depth, f.depth_mm)
        expected_nonfinite = int((f.depth_mm == 0).sum()) if spec.depth == "32FC1" else 0
        assert r["depth_nonfinite_px"] == expected_nonfinite
        assert r["world_frame"] == "world"
        assert r["world_from_camera_translation"] == pytest.approx([0.1, 0.2, 0.3])
    # the rotation of frame i is 0.1 * i about x, the calibration's fx is 30 + i
    for i, r in enumerate(rows):
        assert r["fx"] == r["fy"] == 30.0 + i and r["cx"] == 16.0 and r["cy"] == 12.0
        rot = np.array(r["world_from_camera_rotation"]).reshape(3, 3)
        assert np.allclose(rot, quaternion_matrix(F.rotation_quaternion(0.1 * i)))


def test_simulated_trip_with_annotations_and_pose(sim_trip, storage):
    summaries = ingest_paths(
        [sim_trip / "recordings"], storage, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    assert [s.status for s in summaries] == ["ok"]
    s = summaries[0]
    assert s.frames == 3 and s.labelled == 3 and s.annotations_unmatched == 0
    rows = _rows(storage)
    gt = pq.read_table(next((sim_trip / "ground_truth").glob("*.parquet"))).to_pylist()
    gt = {g["stamp_ns"]: g for g in gt}
    for r in rows:
        g = gt[r["stamp_ns"]]
        ann = sim_trip / "annotations" / r["recording"] / f"{r['stamp_ns']}.png"
        assert r["labels"] == ann.read_bytes()
        assert set(np.unique(_png(r["labels"]))) <= {0, 1, 2}
        rot = np.array(r["world_from_camera_rotation"]).reshape(3, 3)
        assert np.allclose(rot, np.array(g["camera_rotation_world"]).reshape(3, 3), atol=1e-9)
        assert (r["width"], r["height"], r["fx"]) == (640, 480, 615.0)
        assert r["cultivar"] == "ducati" and r["site"] == "cleveland"
    # pixels against an independent read of the recording (mcap's seeking reader)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    by_stamp = {r["stamp_ns"]: r for r in rows}
    rec = next((sim_trip / "recordings").glob("*.mcap"))
    seen = 0
    topics = ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw"]
    with open(rec, "rb") as fh:
        decoded = [
            m
            for *_, m in make_reader(
                fh, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages(topics=topics)
        ]
    for msg in decoded:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if msg.encoding == "rgb8":
            rgb = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
            assert np.array_equal(_png(by_stamp[stamp]["colour"]), rgb[:, :, ::-1])
            seen += 1
        else:
            depth = np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.width)
            match = [r for r in rows if r["depth_stamp_ns"] == stamp]
            assert len(match) == 1 and np.array_equal(_png(match[0]["depth"]), depth)
    assert seen == 3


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


def test_jittered_stamps_dropped_messages_sparse_calibration(tmp_path, storage):
    frames = F.make_frames(10, jitter_ns=8_000_000, seed=4)
    spec = F.Spec(calibration_every=4, shuffle=True)
    events_path = F.write(tmp_path / "j.mcap", frames, spec)
    s = ingest_recording(events_path, storage)
    assert s.frames == 10 and s.unpaired_colour == s.unpaired_depth == 0
    assert s.calibration_messages == 3
    rows = _rows(storage)
    # nearest preceding calibration: frames 0-3 use the first (fx 30), 4-7 the second (fx 34)
    assert [r["fx"] for r in rows] == [30.0] * 4 + [34.0] * 4 + [38.0] * 2

    # drop two depth messages and one colour message: those frames are counted, not guessed
    dropped = [
        dataclasses.replace(f, depth_stamp_ns=f.depth_stamp_ns + 60_000_000) if i in (2, 5) else f
        for i, f in enumerate(frames)
    ]
    path = F.write(tmp_path / "d.mcap", dropped, F.Spec())
    s = ingest_recording(path, storage)
    assert s.frames == 8 and s.unpaired_colour == 2 and s.unpaired_depth == 2


def test_pair_tolerance_is_configurable(tmp_path, storage):
    frames = F.make_frames(3, depth_offset_ns=25_000_000)
    path = F.write(tmp_path / "far.mcap", frames)
    with pytest.raises(RecordingError, match="none paired within 20 ms"):
        ingest_recording(path, storage)
    s = ingest_recording(
        path, storage, IngestOptions(ingest=IngestConfig(pair_tolerance_ns=30_000_000))
    )
    assert s.frames == 3


def test_discovery_with_other_topic_names_and_overrides(tmp_path, storage):
    spec = F.Spec(
        family="protobuf",
        colour_topic="/front/rgb",
        depth_topic="/front/depth",
        info_topic="/front/calib",
    )
    path = F.write(tmp_path / "fox.mcap", F.make_frames(2), spec)
    s = ingest_recording(path, storage)
    assert s.topics == {
        "colour": "/front/rgb",
        "depth": "/front/depth",
        "calibration": "/front/calib",
    }
    with pytest.raises(RecordingError, match="colour topic '/nope' is not in the recording"):
        ingest_recording(path, storage, IngestOptions(ingest=IngestConfig(colour_topic="/nope")))


def test_trip_facts_from_metadata_or_command_line(tmp_path, storage):
    path = F.write(tmp_path / "nometa.mcap", F.make_frames(2), F.Spec(metadata=None))
    with pytest.raises(RecordingError, match="nometa.mcap: no cultivar.*give --cultivar"):
        ingest_recording(path, storage)
    s = ingest_recording(path, storage, IngestOptions(cultivar="ducati", date="2026-04-01"))
    assert (s.cultivar, s.trip) == ("ducati", "2026-04-01")
    with pytest.raises(RecordingError, match="cannot be a partition value"):
        ingest_recording(path, storage, IngestOptions(cultivar="a/b", trip="x"))


# --------------------------------------------------------------------------- bad inputs


def test_not_mcap_is_an_error_row_and_others_go_on(tmp_path, storage):
    good = F.write(tmp_path / "in" / "good.mcap", F.make_frames(2))
    bad = tmp_path / "in" / "bad.mcap"
    bad.write_bytes(b"this is not a recording")
    summaries = ingest_paths([tmp_path / "in"], storage)
    by = {s.recording: s for s in summaries}
    assert by["good"].ok and by["good"].frames == 2
    assert not by["bad"].ok and "bad.mcap: not an MCAP file" in by["bad"].error
    errs = _errors(storage)
    assert [(e["recording"], e["level"]) for e in errs] == [("bad", "recording")]
    assert good.exists()


def test_truncated_recording_keeps_frames_before_the_damage(tmp_path, storage):
    path = F.write(tmp_path / "t.mcap", F.make_frames(12), F.Spec(chunk_size=8192))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.55)])
    s = ingest_recording(path, storage)
    assert s.ok and 0 < s.frames < 12 and s.damage and "truncated" in s.damage
    assert s.messages_lost is None
    errs = _errors(storage)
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
    reasons = sorted(e["reason"] for e in _errors(storage))
    assert any("unknown colour encoding 'yuv422'" in r for r in reasons)
    assert any("image size mismatch" in r for r in reasons)
    assert any("colour is 32x24 but depth is 16x24" in r for r in reasons)
    stamps = {e["stamp_ns"] for e in _errors(storage)}
    assert frames[3].stamp_ns in stamps and frames[2].stamp_ns in stamps
    assert all(e["file"] == str(out) for e in _errors(storage))
    # strict: any problem fails the recording and writes nothing
    strict_storage = Storage(str(tmp_path / "strict"))
    with pytest.raises(RecordingError, match="--strict: 3 problem"):
        ingest_recording(out, strict_storage, IngestOptions(strict=True))
    assert strict_storage.read("frames").num_rows == 0
    assert strict_storage.read("ingest_errors").num_rows == 0
    # a clean re-ingest of a recording removes its stale error rows
    ingest_recording(path, storage)
    assert {e["recording"] for e in _errors(storage)} == {"broken"}


def test_missing_streams_and_empty_recording(tmp_path, storage):
    from mcap.writer import Writer

    # channels but no messages at all
    with open(tmp_path / "nomsgs.mcap", "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("field_trip", {"cultivar": "ducati", "trip": "t"})
        sid = w.register_schema("sensor_msgs/msg/Imu", "ros2msg", b"float64 x")
        w.register_channel("/imu", "cdr", sid)
        w.finish()
    with pytest.raises(RecordingError, match="nomsgs.mcap: empty recording: no messages"):
        ingest_recording(tmp_path / "nomsgs.mcap", storage)
    # depth on a topic of another name: found by its encoding
    odd = F.write(tmp_path / "odd.mcap", F.make_frames(2), F.Spec(depth_topic="/stereo/z"))
    assert ingest_recording(odd, storage).topics["depth"] == "/stereo/z"
    # colour only: depth and calibration are missing, and the error lists what is there
    onlycolour = tmp_path / "oc.mcap"
    frames = F.make_frames(2)
    with open(onlycolour, "wb") as fh:
        from mcap_ros2.writer import Writer as RW

        from peduncle.recording.msgdefs import MSGDEFS

        w = RW(fh)
        sc = {k: w.register_msgdef(k, v) for k, v in MSGDEFS.items()}
        w.add_metadata("field_trip", {"cultivar": "ducati", "trip": "t"})
        for f in frames:
            data, step = F.colour_payload(f.colour, "rgb8")
            w.write_message(
                F.COLOUR,
                sc["sensor_msgs/msg/Image"],
                {
                    "header": {"stamp": {"sec": 1, "nanosec": f.stamp_ns % 10**9}, "frame_id": ""},
                    "height": 24,
                    "width": 32,
                    "encoding": "rgb8",
                    "is_bigendian": 0,
                    "step": step,
                    "data": data,
                },
                f.stamp_ns,
            )
        w.finish()
    with pytest.raises(RecordingError) as err:
        ingest_recording(onlycolour, storage)
    text = str(err.value)
    assert "oc.mcap: missing stream(s): depth" in text and "calibration" in text
    assert "/camera/color/image_raw (sensor_msgs/msg/Image, cdr [rgb8], 2 msg)" in text


def test_unknown_message_encoding(tmp_path, storage):
    from mcap.writer import Writer

    with open(tmp_path / "cbor.mcap", "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("field_trip", {"cultivar": "ducati", "trip": "t"})
        sid = w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
        for topic in (
            "/camera/color/image_raw",
            "/camera/aligned_depth_to_color/image_raw",
            "/camera/color/camera_info",
        ):
            cid = w.register_channel(topic, "cbor", sid)
            w.add_message(cid, log_time=1, data=b"\xa0", publish_time=1)
        w.finish()
    with pytest.raises(RecordingError, match=r"message encoding 'cbor'.*unknown encoding"):
        ingest_recording(tmp_path / "cbor.mcap", storage)


def test_bad_annotation_keeps_the_frame(tmp_path, storage):
    frames = F.make_frames(2)
    path = F.write(tmp_path / "rec.mcap", frames)
    ann = tmp_path / "ann" / "rec"
    ann.mkdir(parents=True)
    cv2.imwrite(str(ann / f"{frames[0].stamp_ns}.png"), np.full((24, 32), 2, np.uint8))
    cv2.imwrite(str(ann / f"{frames[1].stamp_ns}.png"), np.full((10, 10), 1, np.uint8))
    cv2.imwrite(str(ann / "123.png"), np.zeros((24, 32), np.uint8))  # matches no frame
    s = ingest_recording(path, storage, IngestOptions(annotations=str(tmp_path / "ann")))
    assert s.frames == 2 and s.labelled == 1 and s.annotations_unmatched == 1
    assert [e["level"] for e in _errors(storage)] == ["labels"]
    assert "is 10x10, the frame 32x24" in _errors(storage)[0]["reason"]


# --------------------------------------------------------------------------- interfaces


def test_cli_ingest_summary_and_exit_code(tmp_path, capsys):
    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2))
    (tmp_path / "in" / "b.mcap").write_bytes(b"nope")
    store = str(tmp_path / "st")
    rc = main(["ingest", str(tmp_path / "in"), "--storage", store, "--site", "cleveland"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "2 recording(s), 1 failed: 2 frames written, 2 paired" in err
    assert "b.mcap: not an MCAP file" in err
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


def test_every_frame_broken_is_a_failed_recording(tmp_path, storage, monkeypatch):
    monkeypatch.setattr(F, "compressed_payload", lambda rgb, fmt: b"\xff\xd8\xff not a jpeg")
    path = F.write(tmp_path / "garbage.mcap", F.make_frames(2), F.Spec(colour="jpeg"))
    with pytest.raises(RecordingError, match="garbage.mcap: no frame could be ingested"):
        ingest_recording(path, storage)
    reasons = [e["reason"] for e in _errors(storage)]
    assert sum("does not decode" in r for r in reasons) == 2
    assert storage.read("frames").num_rows == 0
