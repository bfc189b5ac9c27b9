"""Damaged recordings made from valid ones: byte-level damage and message-level damage.

``ros2_messages`` gives the messages of a valid ROS 2 recording (the factory's frames) as plain
dicts; the message-level cases edit that list and ``write_ros2`` writes it. Byte-level cases
cut or flip bytes of a valid file at places found with ``layout``.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.records import Chunk, DataEnd, Footer, Header
from mcap.stream_reader import StreamReader

from peduncle.recording.msgdefs import MSGDEFS
from tests.recording import factory as F

META = {"cultivar": "ducati", "site": "giru", "date": "2026-03-02", "trip": "t1"}


@dataclass
class Msg:
    topic: str
    schema: str  # key of MSGDEFS (or of the `msgdefs` given to write_ros2)
    fields: dict
    log_time: int


def _hdr(ns: int) -> dict:
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": F.CAMERA_FRAME}


def image(ns: int, width: int, height: int, encoding: str, data: bytes, step: int) -> dict:
    return {
        "header": _hdr(ns),
        "height": height,
        "width": width,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": step,
        "data": data,
    }


def camera_info(ns: int, width: int, height: int, k: list[float]) -> dict:
    return {
        "header": _hdr(ns),
        "height": height,
        "width": width,
        "distortion_model": "plumb_bob",
        "d": [0.0] * 5,
        "k": k,
        "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        "p": [0.0] * 12,
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def ros2_messages(frames: list[F.Frame], depth: str = "16UC1") -> list[Msg]:
    """Colour (rgb8), depth, one CameraInfo per frame: a valid recording's messages."""
    out = []
    for f in frames:
        h, w = f.colour.shape[:2]
        data, step = F.colour_payload(f.colour, "rgb8")
        out.append(
            Msg(
                F.COLOUR,
                "sensor_msgs/msg/Image",
                image(f.stamp_ns, w, h, "rgb8", data, step),
                f.stamp_ns + 5_000_000,
            )
        )
        ddata, dstep = F.depth_payload(f.depth_mm, depth, nonfinite=False)
        out.append(
            Msg(
                F.DEPTH,
                "sensor_msgs/msg/Image",
                image(f.depth_stamp_ns, w, h, depth, ddata, dstep),
                f.depth_stamp_ns + 6_000_000,
            )
        )
        k = [30.0, 0.0, w / 2, 0.0, 30.0, h / 2, 0.0, 0.0, 1.0]
        out.append(
            Msg(
                F.INFO,
                "sensor_msgs/msg/CameraInfo",
                camera_info(f.stamp_ns, w, h, k),
                f.stamp_ns + 5_000_000,
            )
        )
    return out


def write_ros2(
    path: Path,
    msgs: list[Msg],
    metadata: dict[str, str] | None = None,
    msgdefs: dict[str, str] | None = None,
    chunk_size: int = 4096,
) -> Path:
    from mcap_ros2.writer import Writer

    path.parent.mkdir(parents=True, exist_ok=True)
    defs = {**MSGDEFS, **(msgdefs or {})}
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        schemas = {}
        if metadata is not None:
            w.add_metadata("field_trip", metadata)
        for m in msgs:
            if m.schema not in schemas:
                schemas[m.schema] = w.register_msgdef(m.schema, defs[m.schema])
            w.write_message(m.topic, schemas[m.schema], m.fields, m.log_time)
        w.finish()
    return path


# --------------------------------------------------------------------------- byte layout


@dataclass
class Layout:
    size: int
    header: tuple[int, int] = (0, 0)
    chunks: list[tuple[int, int]] = field(default_factory=list)  # (start, end)
    messages: list[tuple[int, int]] = field(default_factory=list)  # unchunked message records
    data_end: tuple[int, int] = (0, 0)
    summary: tuple[int, int] = (0, 0)  # after DataEnd up to the footer
    footer: tuple[int, int] = (0, 0)


def layout(path: Path) -> Layout:
    """Where each top-level record of a valid MCAP file lies."""
    from mcap.records import Message

    data = Path(path).read_bytes()
    out = Layout(len(data))
    pos = 8
    with open(path, "rb") as fh:
        fh.seek(8)
        reader = StreamReader(fh, skip_magic=True, emit_chunks=True)
        for record in reader.records:
            end = fh.tell() if not isinstance(record, Footer) else len(data) - 8
            if isinstance(record, Header):
                out.header = (pos, end)
            elif isinstance(record, Chunk):
                out.chunks.append((pos, end))
            elif isinstance(record, Message):
                out.messages.append((pos, end))
            elif isinstance(record, DataEnd):
                out.data_end = (pos, end)
                out.summary = (end, end)
            elif isinstance(record, Footer):
                out.footer = (pos, end)
                out.summary = (out.summary[0], pos)
            pos = end
    return out


def truncated(src: Path, dst: Path, offset: int) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes()[:offset])
    return dst


def flipped(src: Path, dst: Path, offsets: list[int], value: int | None = None) -> Path:
    data = bytearray(src.read_bytes())
    for o in offsets:
        data[o] = value if value is not None else data[o] ^ 0xFF
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(bytes(data))
    return dst


def chunk_fields(path: Path, chunk: tuple[int, int]) -> dict[str, int]:
    """Offsets of a chunk record's fields: uncompressed size, CRC, first data byte."""
    start = chunk[0]
    # opcode(1) length(8) message_start(8) message_end(8) uncompressed_size(8) crc(4)
    # compression(4 + n) records(8 + m)
    data = Path(path).read_bytes()
    comp_len = struct.unpack_from("<I", data, start + 37)[0]
    return {
        "uncompressed_size": start + 25,
        "crc": start + 33,
        "records": start + 37 + 4 + comp_len + 8,
    }


def png_claiming(width: int, height: int) -> bytes:
    """A PNG signature and IHDR claiming width x height, then nothing worth decoding."""
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    crc = zlib.crc32(b"IHDR" + ihdr)
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + ihdr
        + struct.pack(">I", crc)
        + b"\0" * 32
    )


def write_json_unchunked(path: Path, frames: list[F.Frame]) -> Path:
    return F.write(path, frames, F.Spec(family="json", use_chunking=False, tf=False))


def write_cbor(path: Path) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("field_trip", META)
        sid = w.register_schema(
            "sensor_msgs/msg/Image", "ros2msg", MSGDEFS["sensor_msgs/msg/Image"].encode()
        )
        for topic in (F.COLOUR, F.DEPTH, F.INFO):
            cid = w.register_channel(topic, "cbor", sid)
            w.add_message(cid, log_time=1, data=b"\xa0", publish_time=1)
        w.finish()
    return path


def write_undeclared_channel(path: Path, frames: list[F.Frame]) -> Path:
    """A valid unchunked recording, then a message on a channel id nobody declared."""
    from mcap.writer import Writer

    msgs = ros2_messages(frames)
    with open(path, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start(profile="ros2", library="tests")
        w.add_metadata("field_trip", META)
        sids, cids = {}, {}
        from mcap_ros2._dynamic import serialize_dynamic

        encoders = {}
        for m in msgs:
            if m.schema not in sids:
                sids[m.schema] = w.register_schema(m.schema, "ros2msg", MSGDEFS[m.schema].encode())
                encoders[m.schema] = serialize_dynamic(m.schema, MSGDEFS[m.schema])[m.schema]
            if m.topic not in cids:
                cids[m.topic] = w.register_channel(m.topic, "cdr", sids[m.schema])
            w.add_message(
                cids[m.topic],
                log_time=m.log_time,
                data=encoders[m.schema](m.fields),
                publish_time=m.log_time,
            )
            if m is msgs[len(msgs) // 2]:
                w.add_message(999, log_time=m.log_time, data=b"\0" * 8, publish_time=m.log_time)
        w.finish()
    return path


def nan_depth(mm: np.ndarray) -> tuple[bytes, int]:
    """32FC1 depth with NaN, +inf, -inf and negative values among valid metres."""
    arr = (mm.astype(np.float32) / 1000.0).astype("<f4")
    flat = arr.reshape(-1)
    flat[0], flat[1], flat[2], flat[3], flat[4] = np.nan, np.inf, -np.inf, -0.5, -2.0
    return arr.tobytes(), arr.strides[0]


def dumps(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True)
