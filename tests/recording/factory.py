"""Recordings written by the tests with the mcap writers, in every supported encoding.

``ros2``: mcap_ros2.writer.Writer with the ROS 2 msgdefs (CDR); ``protobuf``:
mcap_protobuf.writer.Writer with the foxglove_schemas_protobuf classes; ``json``: the plain
mcap.writer.Writer with JSON schemas and JSON messages, as Foxglove's JSON channels are.
"""

from __future__ import annotations

import base64
import json
import random
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from peduncle.recording.msgdefs import MSGDEFS

COLOUR = "/camera/color/image_raw"
COMPRESSED = "/camera/color/image_raw/compressed"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
INFO = "/camera/color/camera_info"
TF = "/tf"
T0 = 1_772_438_400_000_000_000
CAMERA_FRAME = "camera_color_optical_frame"


@dataclass
class Frame:
    stamp_ns: int
    depth_stamp_ns: int
    colour: np.ndarray  # RGB uint8 (h, w, 3)
    depth_mm: np.ndarray  # uint16 (h, w)


def make_frames(
    n: int = 4,
    width: int = 32,
    height: int = 24,
    seed: int = 0,
    period_ns: int = 100_000_000,
    jitter_ns: int = 0,
    depth_offset_ns: int = 2_000_000,
) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    t = T0
    for _ in range(n):
        t += period_ns
        colour = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        depth = rng.integers(150, 3000, (height, width), dtype=np.uint16)
        depth[rng.random((height, width)) < 0.05] = 0
        j = int(rng.integers(-jitter_ns, jitter_ns + 1)) if jitter_ns else 0
        frames.append(Frame(t, t + depth_offset_ns + j, colour, depth))
    return frames


@dataclass
class Spec:
    """What to write; every field has the robot's default."""

    family: str = "ros2"  # ros2 | protobuf | json
    colour: str = "rgb8"  # rgb8 bgr8 rgba8 bgra8 mono8 | jpeg png (compressed)
    depth: str = "16UC1"  # 16UC1 | 32FC1
    colour_topic: str | None = None  # default: COLOUR or COMPRESSED
    depth_topic: str = DEPTH
    info_topic: str = INFO
    tf: bool = True
    metadata: dict[str, str] | None = field(
        default_factory=lambda: {
            "cultivar": "ducati",
            "site": "giru",
            "date": "2026-03-02",
            "trip": "t1",
            "robot": "harvey",
        }
    )
    calibration_every: int = 1  # a CameraInfo with every n-th frame (0: one at the start)
    shuffle: bool = False  # write messages in a random order (log times stay true)
    chunk_size: int = 64 * 1024
    compression: CompressionType = CompressionType.ZSTD
    use_chunking: bool = True  # json family only (the plain mcap writer)
    nonfinite: bool = True  # 32FC1: put NaN/inf where the depth is 0
    fx: float = 30.0


def colour_payload(rgb: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """(data, step) of a raw colour image in `encoding`."""
    if encoding == "rgb8":
        arr = rgb
    elif encoding == "bgr8":
        arr = rgb[:, :, ::-1]
    elif encoding == "rgba8":
        arr = np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])
    elif encoding == "bgra8":
        arr = np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 255, np.uint8)])
    elif encoding == "mono8":
        arr = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    else:
        raise ValueError(encoding)
    arr = np.ascontiguousarray(arr)
    return arr.tobytes(), arr.strides[0]


def expected_colour(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """What cv2.imdecode(IMREAD_UNCHANGED) gives back from the stored colour PNG."""
    if encoding == "mono8":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(rgb[:, :, ::-1])


def depth_payload(mm: np.ndarray, encoding: str, nonfinite: bool = True) -> tuple[bytes, int]:
    if encoding == "16UC1":
        arr = mm.astype("<u2")
    elif encoding == "32FC1":
        arr = (mm.astype(np.float32) / 1000.0).astype("<f4")
        if nonfinite:
            zero = np.flatnonzero(mm.ravel() == 0)
            flat = arr.reshape(-1)
            flat[zero[::2]] = np.nan
            flat[zero[1::2]] = np.inf
    else:
        raise ValueError(encoding)
    return arr.tobytes(), arr.strides[0]


def compressed_payload(rgb: np.ndarray, fmt: str) -> bytes:
    ext = ".jpg" if fmt == "jpeg" else ".png"
    ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def rotation_quaternion(angle: float) -> tuple[float, float, float, float]:
    """Rotation about x by `angle` (x, y, z, w)."""
    return (float(np.sin(angle / 2)), 0.0, 0.0, float(np.cos(angle / 2)))


# --------------------------------------------------------------------------- messages as dicts


def _ros_stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _events(frames: list[Frame], spec: Spec) -> list[tuple[str, str, int, dict]]:
    """(topic, kind, log_time, fields) of every message, in family-neutral form."""
    compressed = spec.colour in ("jpeg", "png")
    ctopic = spec.colour_topic or (COMPRESSED if compressed else COLOUR)
    h, w = frames[0].colour.shape[:2]
    events = []
    for i, f in enumerate(frames):
        if compressed:
            events.append(
                (
                    ctopic,
                    "compressed",
                    f.stamp_ns + 5_000_000,
                    {
                        "stamp": f.stamp_ns,
                        "format": spec.colour,
                        "data": compressed_payload(f.colour, spec.colour),
                    },
                )
            )
        else:
            data, step = colour_payload(f.colour, spec.colour)
            events.append(
                (
                    ctopic,
                    "image",
                    f.stamp_ns + 5_000_000,
                    {
                        "stamp": f.stamp_ns,
                        "encoding": spec.colour,
                        "data": data,
                        "step": step,
                        "width": w,
                        "height": h,
                    },
                )
            )
        data, step = depth_payload(f.depth_mm, spec.depth, spec.nonfinite)
        events.append(
            (
                spec.depth_topic,
                "image",
                f.depth_stamp_ns + 6_000_000,
                {
                    "stamp": f.depth_stamp_ns,
                    "encoding": spec.depth,
                    "data": data,
                    "step": step,
                    "width": w,
                    "height": h,
                },
            )
        )
        if (spec.calibration_every and i % spec.calibration_every == 0) or (
            not spec.calibration_every and i == 0
        ):
            events.append(
                (
                    spec.info_topic,
                    "calibration",
                    f.stamp_ns + 5_000_000,
                    {
                        "stamp": f.stamp_ns,
                        "width": w,
                        "height": h,
                        "fx": spec.fx + i,
                        "cx": w / 2,
                        "cy": h / 2,
                    },
                )
            )
        if spec.tf:
            events.append(
                (
                    TF,
                    "tf",
                    f.stamp_ns + 5_000_000,
                    {"stamp": f.stamp_ns, "rotation": rotation_quaternion(0.1 * i)},
                )
            )
    if spec.shuffle:
        random.Random(7).shuffle(events)
    return events


def write(path: Path, frames: list[Frame], spec: Spec | None = None) -> Path:
    spec = spec or Spec()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    events = _events(frames, spec)
    with open(path, "wb") as fh:
        if spec.family == "ros2":
            _write_ros2(fh, events, spec)
        elif spec.family == "protobuf":
            _write_protobuf(fh, events, spec)
        elif spec.family == "json":
            _write_json(fh, events, spec)
        else:
            raise ValueError(spec.family)
    return path


def _k(e: dict) -> list[float]:
    return [e["fx"], 0.0, e["cx"], 0.0, e["fx"], e["cy"], 0.0, 0.0, 1.0]


def _write_ros2(fh, events, spec: Spec) -> None:
    from mcap_ros2.writer import Writer

    w = Writer(fh, chunk_size=spec.chunk_size, compression=spec.compression)
    s = {k: w.register_msgdef(k, v) for k, v in MSGDEFS.items()}
    if spec.metadata is not None:
        w.add_metadata("field_trip", spec.metadata)
    for topic, kind, log, e in events:
        header = {"stamp": _ros_stamp(e["stamp"]), "frame_id": CAMERA_FRAME}
        if kind == "image":
            msg = {
                "header": header,
                "height": e["height"],
                "width": e["width"],
                "encoding": e["encoding"],
                "is_bigendian": 0,
                "step": e["step"],
                "data": e["data"],
            }
            w.write_message(topic, s["sensor_msgs/msg/Image"], msg, log)
        elif kind == "compressed":
            msg = {"header": header, "format": e["format"], "data": e["data"]}
            w.write_message(topic, s["sensor_msgs/msg/CompressedImage"], msg, log)
        elif kind == "calibration":
            msg = {
                "header": header,
                "height": e["height"],
                "width": e["width"],
                "distortion_model": "plumb_bob",
                "d": [0.0] * 5,
                "k": _k(e),
                "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "p": [0.0] * 12,
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            }
            w.write_message(topic, s["sensor_msgs/msg/CameraInfo"], msg, log)
        else:
            x, y, z, qw = e["rotation"]
            msg = {
                "transforms": [
                    {
                        "header": {"stamp": _ros_stamp(e["stamp"]), "frame_id": "world"},
                        "child_frame_id": CAMERA_FRAME,
                        "transform": {
                            "translation": {"x": 0.1, "y": 0.2, "z": 0.3},
                            "rotation": {"x": x, "y": y, "z": z, "w": qw},
                        },
                    }
                ]
            }
            w.write_message(topic, s["tf2_msgs/msg/TFMessage"], msg, log)
    w.finish()


def _write_protobuf(fh, events, spec: Spec) -> None:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    w = Writer(fh, chunk_size=spec.chunk_size, compression=spec.compression)
    if spec.metadata is not None:
        w.add_metadata("field_trip", spec.metadata)
    for topic, kind, log, e in events:
        if kind == "image":
            msg = RawImage(
                frame_id=CAMERA_FRAME,
                width=e["width"],
                height=e["height"],
                encoding=e["encoding"],
                step=e["step"],
                data=e["data"],
            )
        elif kind == "compressed":
            msg = CompressedImage(frame_id=CAMERA_FRAME, format=e["format"], data=e["data"])
        elif kind == "calibration":
            msg = CameraCalibration(
                frame_id=CAMERA_FRAME,
                width=e["width"],
                height=e["height"],
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=_k(e),
                R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                P=[0.0] * 12,
            )
        else:
            x, y, z, qw = e["rotation"]
            msg = FrameTransform(parent_frame_id="world", child_frame_id=CAMERA_FRAME)
            msg.translation.x, msg.translation.y, msg.translation.z = 0.1, 0.2, 0.3
            msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = x, y, z, qw
        msg.timestamp.FromNanoseconds(e["stamp"])
        w.write_message(topic, msg, log_time=log, publish_time=log)
    w.finish()


_JSON_SCHEMAS = {
    "image": "foxglove.RawImage",
    "compressed": "foxglove.CompressedImage",
    "calibration": "foxglove.CameraCalibration",
    "tf": "foxglove.FrameTransform",
}


def _write_json(fh, events, spec: Spec) -> None:
    w = McapWriter(
        fh, chunk_size=spec.chunk_size, compression=spec.compression, use_chunking=spec.use_chunking
    )
    w.start(profile="", library="peduncle-tests")
    if spec.metadata is not None:
        w.add_metadata("field_trip", spec.metadata)
    schema_ids, channel_ids = {}, {}
    for topic, kind, log, e in events:
        if kind not in schema_ids:
            schema = {"title": _JSON_SCHEMAS[kind], "type": "object"}
            schema_ids[kind] = w.register_schema(
                _JSON_SCHEMAS[kind], "jsonschema", json.dumps(schema).encode()
            )
        if topic not in channel_ids:
            channel_ids[topic] = w.register_channel(topic, "json", schema_ids[kind])
        ts = {"sec": e["stamp"] // 1_000_000_000, "nsec": e["stamp"] % 1_000_000_000}
        if kind == "image":
            msg = {
                "timestamp": ts,
                "frame_id": CAMERA_FRAME,
                "width": e["width"],
                "height": e["height"],
                "encoding": e["encoding"],
                "step": e["step"],
                "data": base64.b64encode(e["data"]).decode(),
            }
        elif kind == "compressed":
            msg = {
                "timestamp": ts,
                "frame_id": CAMERA_FRAME,
                "format": e["format"],
                "data": base64.b64encode(e["data"]).decode(),
            }
        elif kind == "calibration":
            msg = {
                "timestamp": ts,
                "frame_id": CAMERA_FRAME,
                "width": e["width"],
                "height": e["height"],
                "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": _k(e),
                "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "P": [0.0] * 12,
            }
        else:
            x, y, z, qw = e["rotation"]
            msg = {
                "timestamp": ts,
                "parent_frame_id": "world",
                "child_frame_id": CAMERA_FRAME,
                "translation": {"x": 0.1, "y": 0.2, "z": 0.3},
                "rotation": {"x": x, "y": y, "z": z, "w": qw},
            }
        w.add_message(
            channel_ids[topic], log_time=log, data=json.dumps(msg).encode(), publish_time=log
        )
    w.finish()
