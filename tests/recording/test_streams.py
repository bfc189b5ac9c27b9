from collections import Counter

import pytest

from peduncle.config import IngestConfig
from peduncle.recording.reader import RecordingError
from peduncle.recording.streams import TopicInfo, select_streams


def _t(topic, schema, role, kind=None, encoding="cdr", err=None):
    kinds = Counter({kind: 3}) if kind else Counter()
    return TopicInfo(
        topic,
        schema,
        encoding,
        role,
        messages=3,
        decode_error=err,
        kinds=kinds,
        encodings=Counter({"x": 3}),
    )


def _topics(*infos):
    return {i.topic: i for i in infos}


ROBOT = _topics(
    _t("/camera/color/image_raw", "sensor_msgs/msg/Image", "image", "colour"),
    _t("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", "image", "depth"),
    _t("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", "calibration"),
)
OTHER = _topics(
    _t("/cam/rgb", "foxglove.RawImage", "image", "colour", "protobuf"),
    _t("/cam/depth", "foxglove.RawImage", "image", "depth", "protobuf"),
    _t("/cam/calib", "foxglove.CameraCalibration", "calibration", encoding="protobuf"),
    _t("/imu", "sensor_msgs/msg/Imu", None),
)


def test_defaults_first():
    s = select_streams("r.mcap", ROBOT, IngestConfig())
    assert (s.colour, s.depth, s.calibration) == (
        "/camera/color/image_raw",
        "/camera/aligned_depth_to_color/image_raw",
        "/camera/color/camera_info",
    )


def test_discovery_by_schema_and_encoding():
    s = select_streams("r.mcap", OTHER, IngestConfig())
    assert (s.colour, s.depth, s.calibration) == ("/cam/rgb", "/cam/depth", "/cam/calib")


def test_ambiguous_lists_candidates_and_the_option():
    topics = {**OTHER, "/cam2/rgb": _t("/cam2/rgb", "foxglove.CompressedImage", "compressed")}
    with pytest.raises(
        RecordingError,
        match=r"colour: /cam/rgb, /cam2/rgb \(choose one with "
        r"--colour-topic",
    ):
        select_streams("r.mcap", topics, IngestConfig())
    s = select_streams("r.mcap", topics, IngestConfig(colour_topic="/cam2/rgb"))
    assert s.colour == "/cam2/rgb"


def test_missing_lists_what_is_there():
    topics = {k: v for k, v in OTHER.items() if k != "/cam/depth"}
    with pytest.raises(RecordingError) as err:
        select_streams("r.mcap", topics, IngestConfig())
    text = str(err.value)
    assert "r.mcap: missing stream(s): depth" in text
    assert "/imu (sensor_msgs/msg/Imu" in text and "/cam/rgb (foxglove.RawImage" in text


def test_overrides_must_exist_and_fit():
    with pytest.raises(RecordingError, match="depth topic '/nope' is not in the recording"):
        select_streams("r.mcap", OTHER, IngestConfig(depth_topic="/nope"))
    with pytest.raises(RecordingError, match="carries foxglove.RawImage colour, not depth"):
        select_streams("r.mcap", OTHER, IngestConfig(depth_topic="/cam/rgb"))


def test_undecodable_stream_says_why():
    topics = dict(ROBOT)
    topics["/camera/color/image_raw"] = _t(
        "/camera/color/image_raw",
        "sensor_msgs/msg/Image",
        "image",
        err="topic x: unknown encoding 'cbor'",
    )
    with pytest.raises(RecordingError, match="unknown encoding 'cbor'"):
        select_streams("r.mcap", topics, IngestConfig())
    unknown = dict(ROBOT)
    unknown["/camera/color/image_raw"] = _t(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", "image", "unknown"
    )
    with pytest.raises(RecordingError, match="are unknown"):
        select_streams("r.mcap", unknown, IngestConfig())


def test_other_topics_of_a_role_chosen_by_default_are_said():
    # a second camera's colour topic beside the default one went unmentioned
    second = _t("/camera2/color/image_raw", "sensor_msgs/msg/Image", "image", "colour")
    s = select_streams("r.mcap", {**ROBOT, second.topic: second}, IngestConfig())
    assert s.colour == "/camera/color/image_raw"
    assert s.passed_over == (
        "colour topic(s) /camera2/color/image_raw not ingested: /camera/color/image_raw was "
        "read (choose another with --colour-topic (ingest.colour_topic))",
    )
    assert select_streams("r.mcap", ROBOT, IngestConfig()).passed_over == ()
    # a topic the user chose: nothing to say
    chosen = IngestConfig(colour_topic="/camera2/color/image_raw")
    assert select_streams("r.mcap", {**ROBOT, second.topic: second}, chosen).passed_over == ()
