"""Bags written by the tests with rosbags' writers: an MCAP recording rewritten as a rosbag2
directory (sqlite3 or mcap storage) or a ROS 1 bag, and compressedDepth payloads as ROS
image_transport's compressed_depth_image_transport writes them.

Messages are decoded from the MCAP with ``mcap_ros2`` and rebuilt field by field as the
target typestore's classes (ROS 1 types have other field names, e.g. ``K`` for ``k``, and a
``seq`` in the header), then serialised by rosbags.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.interfaces import Nodetype
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from peduncle.recording.bags import TRIP_PREFIX

COMPRESSED_DEPTH_SUFFIX = "/compressedDepth"
_DTYPES = {
    "bool": np.bool_,
    "int8": np.int8,
    "uint8": np.uint8,
    "byte": np.uint8,
    "char": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def compressed_depth_payload(mm: np.ndarray) -> bytes:
    """16UC1 depth as compressed_depth_image_transport packs it: ConfigHeader (int32 format
    INV_DEPTH = 0, float32 depthParam[2], unused for 16-bit: 0) then a 16-bit PNG."""
    ok, png = cv2.imencode(".png", np.ascontiguousarray(mm, dtype=np.uint16))
    assert ok
    return struct.pack("<iff", 0, 0.0, 0.0) + png.tobytes()


def compressed_depth_32f_payload(
    metres: np.ndarray, depth_max: float = 10.0, quantisation: float = 100.0
) -> bytes:
    """32FC1 depth as compressed_depth_image_transport packs it: quantised inverse depth
    v = A / d + B (A = q (q + 1), B = 1 - A / depth_max; 0 for no depth or beyond depth_max)."""
    a = np.float32(quantisation * (quantisation + 1.0))
    b = np.float32(1.0 - a / np.float32(depth_max))
    d = metres.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where((d < depth_max) & (d > 0), a / d + b, 0)
    ok, png = cv2.imencode(".png", inv.astype(np.uint16))
    assert ok
    return struct.pack("<iff", 0, float(a), float(b)) + png.tobytes()


def _attr(obj: Any, name: str) -> Any:
    for n in (name, name.lower()):
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return None  # e.g. a ROS 1 header's seq


def _base(value: Any, typ: str) -> Any:
    if typ == "string":
        return str(value or "")
    if typ == "bool":
        return bool(value)
    if typ in ("float32", "float64"):
        return float(value or 0.0)
    return int(value or 0)


def convert(obj: Any, typename: str, store) -> Any:
    """`obj` (any object or dict with the fields, case-insensitive) as `store`'s `typename`."""
    _, fields = store.fielddefs[typename]
    kwargs = {}
    for name, (kind, desc) in fields:
        value = _attr(obj, name)
        if kind == Nodetype.BASE:
            kwargs[name] = _base(value, desc[0])
        elif kind == Nodetype.NAME:
            kwargs[name] = convert(value if value is not None else {}, desc, store)
        else:
            (sub_kind, sub_desc), size = desc
            items = value if value is not None else ([0] * size if size else [])
            if sub_kind == Nodetype.BASE and sub_desc[0] in _DTYPES:
                dtype = _DTYPES[sub_desc[0]]
                if dtype is np.uint8 and isinstance(items, (bytes, bytearray, memoryview)):
                    kwargs[name] = np.frombuffer(bytes(items), np.uint8)
                else:
                    kwargs[name] = np.asarray(list(items), dtype=dtype)
            elif sub_kind == Nodetype.BASE:
                kwargs[name] = [_base(v, sub_desc[0]) for v in items]
            else:
                kwargs[name] = [convert(v, sub_desc, store) for v in items]
    return store.types[typename](**kwargs)


def _messages(mcap_path: Path):
    """(topic, schema name, log time, decoded message) of a ROS 2 MCAP, and its metadata."""
    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        out = [
            (channel.topic, schema.name, message.log_time, msg)
            for schema, channel, message, msg in reader.iter_decoded_messages()
        ]
    return out, metadata


def png_depth(depth: np.ndarray, index: int) -> tuple[str, bytes]:  # noqa: ARG001
    """The (format, payload) of a depth image as compressed_depth_image_transport sends it."""
    return "16UC1; compressedDepth png", compressed_depth_payload(depth)


DepthPacker = Callable[[np.ndarray, int], tuple[str, bytes]]


def _compressed_depth(msg: Any, store, index: int, pack: DepthPacker) -> Any:
    header = convert(msg.header, "std_msgs/msg/Header", store)
    depth = np.frombuffer(bytes(msg.data), np.uint16).reshape(msg.height, msg.width)
    cls = store.types["sensor_msgs/msg/CompressedImage"]
    fmt, payload = pack(depth, index)
    return cls(header=header, format=fmt, data=np.frombuffer(payload, np.uint8))


def _rebuilt(mcap_path: Path, store, depth_topic: str | None, pack: DepthPacker):
    """(topic, msgtype, log time, rosbags message): depth on `depth_topic` as compressedDepth
    (`pack`: the depth message's number -> format and payload) on `depth_topic +
    /compressedDepth`."""
    messages, metadata = _messages(mcap_path)
    out = []
    for topic, schema, log_time, msg in messages:
        if topic == depth_topic:
            n = sum(t == topic + COMPRESSED_DEPTH_SUFFIX for t, _, _, _ in out)
            out.append(
                (
                    topic + COMPRESSED_DEPTH_SUFFIX,
                    "sensor_msgs/msg/CompressedImage",
                    log_time,
                    _compressed_depth(msg, store, n, pack),
                )
            )
        else:
            out.append((topic, schema, log_time, convert(msg, schema, store)))
    return out, metadata


def write_rosbag2(
    mcap_path: Path,
    out: Path,
    depth_topic: str | None = None,
    storage: str = "sqlite3",
    trip_facts: bool = True,
    pack: DepthPacker = png_depth,
    compression: str | None = None,
) -> Path:
    """The ROS 2 MCAP at `mcap_path` as a rosbag2 directory `out`; depth on `depth_topic` as
    compressedDepth; the field_trip metadata as custom_data ``field_trip.<fact>``;
    `compression`: zstd per ``file`` or per ``message`` (rosbag2's compression_mode)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode

    store = get_typestore(Stores.ROS2_HUMBLE)
    messages, metadata = _rebuilt(mcap_path, store, depth_topic, pack)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    bag = Ros2Writer(out, version=9, storage_plugin=plugin)
    if compression:
        bag.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with bag as writer:
        if trip_facts:
            for key, value in metadata.get("field_trip", {}).items():
                writer.set_custom_data(TRIP_PREFIX + key, value)
        _write_messages(writer, store, messages, store.serialize_cdr)
    return out


def write_rosbag1(
    mcap_path: Path, out: Path, depth_topic: str | None = None, pack: DepthPacker = png_depth
) -> Path:
    """The ROS 2 MCAP at `mcap_path` as a ROS 1 bag `out` (ROS 1 has no metadata: give the
    trip facts when ingesting)."""
    store = get_typestore(Stores.ROS1_NOETIC)
    # tf2_msgs is not in rosbags' ROS 1 store (the bag carries every definition it uses)
    store.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
    messages, _ = _rebuilt(mcap_path, store, depth_topic, pack)
    out.parent.mkdir(parents=True, exist_ok=True)
    with Ros1Writer(out) as writer:
        _write_messages(writer, store, messages, store.serialize_ros1)
    return out


def _write_messages(writer, store, messages, serialize) -> None:  # noqa: ANN001 - rosbags' types
    """Each (topic, type, log time, message) through `writer`, one connection per topic."""
    conns = {}
    for topic, msgtype, log_time, msg in messages:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        writer.write(conns[topic], log_time, serialize(msg, msgtype))
