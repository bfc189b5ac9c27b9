"""Walk 2 per frame, through ingest_recording: recordings in every encoding, pixels, poses and
annotation masks into frames rows."""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.writer import CompressionType

from peduncle.ingest.recordings import IngestOptions, ingest_paths, ingest_recording
from peduncle.recording.decode import quaternion_matrix
from tests.recording import factory as F

from .helpers import frame_rows, ingest_errors, png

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
    rows = frame_rows(storage)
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
        colour = png(r["colour"])
        if spec.colour in ("jpeg", "png"):  # compressed colour keeps its bytes
            assert r["colour_format"] == spec.colour
            assert r["colour"] == F.compressed_payload(f.colour, spec.colour)
        else:
            assert r["colour_format"] == "png"
            assert np.array_equal(colour, F.expected_colour(f.colour, spec.colour))
        depth = png(r["depth"])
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
    rows = frame_rows(storage)
    gt = pq.read_table(next((sim_trip / "ground_truth").glob("*.parquet"))).to_pylist()
    gt = {g["stamp_ns"]: g for g in gt}
    for r in rows:
        g = gt[r["stamp_ns"]]
        ann = sim_trip / "annotations" / r["recording"] / f"{r['stamp_ns']}.png"
        assert r["labels"] == ann.read_bytes()
        assert set(np.unique(png(r["labels"]))) <= {0, 1, 2}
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
            assert np.array_equal(png(by_stamp[stamp]["colour"]), rgb[:, :, ::-1])
            seen += 1
        else:
            depth = np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.width)
            match = [r for r in rows if r["depth_stamp_ns"] == stamp]
            assert len(match) == 1 and np.array_equal(png(match[0]["depth"]), depth)
    assert seen == 3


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
    assert [e["level"] for e in ingest_errors(storage)] == ["labels"]
    assert "is 10x10, the frame 32x24" in ingest_errors(storage)[0]["reason"]
