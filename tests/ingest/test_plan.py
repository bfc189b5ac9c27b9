"""Walk 1, the plan, through ingest_recording: streams, trip facts, pairing, calibrations, and what
fails a recording before any pixel is read."""

from __future__ import annotations

import dataclasses

import pytest

from peduncle.config import IngestConfig
from peduncle.ingest.recordings import IngestOptions, ingest_recording
from peduncle.recording.reader import RecordingError
from tests.recording import factory as F

from .helpers import frame_rows


def test_jittered_stamps_dropped_messages_sparse_calibration(tmp_path, storage):
    frames = F.make_frames(10, jitter_ns=8_000_000, seed=4)
    spec = F.Spec(calibration_every=4, shuffle=True)
    events_path = F.write(tmp_path / "j.mcap", frames, spec)
    s = ingest_recording(events_path, storage)
    assert s.frames == 10 and s.unpaired_colour == s.unpaired_depth == 0
    assert s.calibration_messages == 3
    rows = frame_rows(storage)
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
    s = ingest_recording(path, storage, IngestOptions(ingest=IngestConfig(pair_tolerance_ms=30)))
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


def test_facts_if_missing_fill_in_only_what_the_metadata_lacks(tmp_path, storage):
    # `run field-trip --cultivar`: a ROS 1 bag names no cultivar, and the run had no way to
    # give one; the recordings that name their own must keep it
    bare = F.write(tmp_path / "bare.mcap", F.make_frames(2), F.Spec(metadata=None))
    named = F.write(tmp_path / "named.mcap", F.make_frames(2, seed=3))
    fill = IngestOptions(trip="t1", facts_if_missing={"cultivar": "sven", "site": "ayr"})
    s = ingest_recording(bare, storage, fill)
    assert (s.cultivar, s.site) == ("sven", "ayr")
    s = ingest_recording(named, storage, fill)
    assert (s.cultivar, s.site) == ("ducati", "giru")  # its metadata's
    both = IngestOptions(cultivar="mercuno", facts_if_missing={"cultivar": "sven"})
    assert ingest_recording(named, storage, both).cultivar == "mercuno"  # an override wins
    with pytest.raises(RecordingError, match="'Sven' is not a valid name.*given"):
        ingest_recording(
            bare, storage, IngestOptions(trip="t1", facts_if_missing={"cultivar": "Sven"})
        )


def test_trip_facts_from_metadata_or_command_line(tmp_path, storage):
    path = F.write(tmp_path / "nometa.mcap", F.make_frames(2), F.Spec(metadata=None))
    with pytest.raises(RecordingError, match="nometa.mcap: no cultivar.*give --cultivar"):
        ingest_recording(path, storage)
    s = ingest_recording(path, storage, IngestOptions(cultivar="ducati", date="2026-04-01"))
    assert (s.cultivar, s.trip) == ("ducati", "2026-04-01")
    with pytest.raises(RecordingError, match="cultivar 'a/b' is not a valid name.*give --cultivar"):
        ingest_recording(path, storage, IngestOptions(cultivar="a/b", trip="x"))
    # an open vocabulary, one spelling per name: any slug is a cultivar, capitals are not
    s = ingest_recording(path, storage, IngestOptions(cultivar="california-wonder", trip="x"))
    assert s.cultivar == "california-wonder"
    with pytest.raises(RecordingError, match="'California-Wonder'.*e.g. 'california-wonder'"):
        ingest_recording(path, storage, IngestOptions(cultivar="California-Wonder", trip="x"))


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


def _with_metadata(src, dst, *records: tuple[str, dict]):
    """A copy of the MCAP file `src` with more metadata records after its own."""
    from tests.reliability.test_reingest import reexport

    return reexport(src, dst, more_metadata=records)


def test_field_trip_records_that_disagree_are_an_error_naming_file_key_and_values(
    tmp_path, storage
):
    # sweep 11: a second field_trip record with cultivar=mercuno stored every frame as mercuno
    # (the last record won), 0 errors, exit 0
    src = F.write(tmp_path / "one.mcap", F.make_frames(2))
    two = _with_metadata(src, tmp_path / "two.mcap", ("field_trip", {"cultivar": "mercuno"}))
    with pytest.raises(
        RecordingError,
        match=r"two\.mcap: the recording's 'field_trip' metadata records disagree on cultivar: "
        r"'ducati' vs 'mercuno'; give --cultivar",
    ):
        ingest_recording(two, storage)
    assert not storage.keys("frames")
    # the command line resolves it: its value wins, the other facts are the records'
    s = ingest_recording(two, storage, IngestOptions(cultivar="mercuno"))
    assert s.ok and (s.cultivar, s.site, s.trip) == ("mercuno", "giru", "t1")
    # a repeated identical record, or one adding a key, is no conflict
    same = _with_metadata(
        src, tmp_path / "same.mcap", ("field_trip", {"cultivar": "ducati", "note": "again"})
    )
    assert ingest_recording(same, storage).cultivar == "ducati"
