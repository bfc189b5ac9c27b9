"""Reading recordings message by message, surviving damage; MCAP files record by record.

``walk`` reads any supported recording: MCAP files here, rosbag2 directories and ROS 1 bags in
``bags.py`` (which yields the same triples and fills the same ``Scan``).

The reader walks the file front to back with ``mcap.stream_reader.StreamReader`` (CRCs checked),
so it needs no summary section and does not care about message order or chunk layout. When the
walk hits damage (a truncated file, a corrupt chunk) it stops there, says where, and, when the
file's summary section is intact, resumes at the next whole chunk the chunk index lists; the
messages it could not read are counted against the summary's statistics when there are any.

Messages are decoded with the decoder factories of ``mcap-ros2-support`` (CDR with ``ros2msg``
schemas), ``mcap-protobuf-support`` (protobuf), a JSON decoder for JSON channels, and the
typestores of ``rosbags`` for bags.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """The recording as a whole cannot be ingested; the message names the file and why."""


class JsonDecoderFactory:
    """Decodes channels with message encoding ``json`` (schema ``jsonschema`` or none)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(bytes(data).decode("utf-8"))


class RosbagsDecoderFactory:
    """Decodes bag messages (message encoding ``cdr`` for rosbag2, ``ros1`` for ROS 1) with the
    typestore the bag walk built; its schemas are ``bags.BagSchema`` (encoding ``rosbags``)."""

    def decoder_for(self, message_encoding: str, schema: Any):
        if schema is None or getattr(schema, "encoding", None) != "rosbags":
            return None
        if schema.error:
            raise ValueError(f"type {schema.name}: {schema.error}")
        store, name = schema.typestore, schema.name
        if message_encoding == "cdr":
            return lambda data: store.deserialize_cdr(data, name)
        if message_encoding == "ros1":
            return lambda data: store.deserialize_ros1(data, name)
        return None


@dataclass
class Damage:
    offset: int  # byte offset where reading failed
    size: int  # file size
    reason: str
    resumed_chunks: int = 0  # whole chunks read after the damage, via the summary's index
    lost_chunks: int = 0
    where: str = ""  # bags: where instead of a byte offset (which storage file, after what)
    resumed_what: str = "later chunk(s) from the index"

    def describe(self) -> str:
        if self.where:
            text = f"damaged {self.where}: {self.reason}"
        else:
            text = (
                f"damaged at byte {self.offset} of {self.size} "
                f"({self.size - self.offset} bytes after it): {self.reason}"
            )
        if self.resumed_chunks:
            text += f"; recovered {self.resumed_chunks} {self.resumed_what}"
        return text


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str | None
    schema_encoding: str | None
    schema_id: int = 0

    def describe(self) -> str:
        return f"{self.topic} ({self.schema_name or 'no schema'}, {self.message_encoding})"


@dataclass
class Scan:
    """What one walk over a file found, besides the messages it yielded."""

    path: str
    size: int = 0
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> the first values
    # name -> key -> its values in the order read, where records of one name disagree on a key
    metadata_conflicts: dict[str, dict[str, list[str]]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)  # messages read per channel id
    damage: Damage | None = None
    expected_counts: dict[int, int] | None = None  # from the summary's statistics, if any

    def add_metadata(self, name: str, record: Mapping[str, str]) -> None:
        """Merge one metadata record into `metadata`. An MCAP file may hold several records of
        one name: their keys add up, a key read again with another value is kept in
        `metadata_conflicts` (the first value stays in `metadata`), as overwriting it with the
        last one silently relabelled a whole recording (sweep 11: a second ``field_trip`` record
        with another cultivar)."""
        have = self.metadata.setdefault(name, {})
        for key, value in record.items():
            if key not in have:
                have[key] = value
            elif have[key] != value:
                seen = self.metadata_conflicts.setdefault(name, {}).setdefault(key, [have[key]])
                if value not in seen:
                    seen.append(value)

    @property
    def messages_read(self) -> int:
        return sum(self.counts.values())

    @property
    def messages_lost(self) -> int | None:
        """Messages the file says it has but the walk could not read (None: unknown)."""
        if self.damage is None:
            return 0
        if self.expected_counts is None:
            return None
        return max(0, sum(self.expected_counts.values()) - self.messages_read)


class Decoders:
    """Per-channel decoders, built once per channel from the decoder factories."""

    def __init__(self) -> None:
        self._factories = [
            Ros2DecoderFactory(),
            ProtobufDecoderFactory(),
            JsonDecoderFactory(),
            RosbagsDecoderFactory(),
        ]
        self._cache: dict[int, Callable[[bytes], Any] | str] = {}

    def decoder(
        self, channel: Channel | ChannelInfo, schema: Schema | None
    ) -> Callable[[bytes], Any]:
        """The decoder of a channel; raises RecordingError when no library can decode it."""
        found = self._cache.get(channel.id)
        if found is None:
            found = self._build(channel, schema)
            self._cache[channel.id] = found
        if isinstance(found, str):
            raise RecordingError(found)
        return found

    def _build(
        self, channel: Channel | ChannelInfo, schema: Schema | None
    ) -> Callable[[bytes], Any] | str:
        desc = (
            f"topic {channel.topic}: message encoding {channel.message_encoding!r}, "
            f"schema {schema.name if schema else None!r} "
            f"(schema encoding {schema.encoding if schema else None!r})"
        )
        for factory in self._factories:
            try:
                dec = factory.decoder_for(channel.message_encoding, schema)
            except Exception as exc:  # noqa: BLE001 - a broken schema is reported, not raised
                return f"{desc}: the schema does not load: {exc}"
            if dec is not None:
                return dec
        return (
            f"{desc}: unknown encoding (supported: cdr with ros2msg schemas, protobuf, json, "
            "and rosbag2 / ROS 1 bags)"
        )


def check_magic(path: str) -> int:
    """The file's size; raises RecordingError when it is no MCAP file or empty (``walk`` tells
    the other formats apart before: this is for a file meant to be MCAP)."""
    try:
        size = os.path.getsize(path)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc}") from exc
    if size == 0:
        raise RecordingError(f"{path}: empty file (0 bytes), not an MCAP recording")
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
    if head != MAGIC:
        raise RecordingError(
            f"{path}: not an MCAP file (it starts with {head[:8]!r}, an MCAP file with {MAGIC!r})"
        )
    return size


class _Tell:
    """File wrapper that counts how far the reader got (cheaper than BufferedReader.tell)."""

    def __init__(self, fh: BinaryIO) -> None:
        self.fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self.fh.read(n)
        self.pos += len(data)
        return data

    def tell(self) -> int:
        return self.pos


def _summary(path: str):
    try:
        with open(path, "rb") as fh:
            return SeekingReader(fh).get_summary()
    except Exception:  # noqa: BLE001 - a file without a usable summary is read without one
        return None


def walk(
    path: str, scan: Scan, topics: set[str] | None = None, validate_crcs: bool = True
) -> Iterator[tuple[ChannelInfo, Any, Any]]:
    """Yield (channel, schema, message) of any supported recording (MCAP file, rosbag2
    directory, ROS 1 bag); fill `scan` with channels, metadata, counts and damage. Never raises
    for damage: it stops (or resumes) and records it; raises RecordingError for a file of
    another format, naming the formats read. The same recording walked twice yields the same
    messages (ingest relies on it). A message has ``data`` and ``log_time``."""
    from . import bags  # bags builds on this module's types

    fmt = bags.recording_format(path)
    if fmt == "rosbag2":
        return bags.walk_rosbag2(path, scan, topics, walk_mcap)
    if fmt == "rosbag1":
        return bags.walk_rosbag1(path, scan, topics)
    return walk_mcap(path, scan, topics, validate_crcs)


def walk_mcap(
    path: str, scan: Scan, topics: set[str] | None = None, validate_crcs: bool = True
) -> Iterator[tuple[ChannelInfo, Schema | None, Message]]:
    """Yield (channel, schema, message) of an MCAP file in file order; fill `scan` as `walk`.
    The same file walked twice with the same `validate_crcs` yields the same messages (a chunk
    with a bad CRC is skipped by both walks or by neither)."""
    scan.size = check_magic(path)
    schemas: dict[int, Schema] = {}
    last_good = len(MAGIC)
    with open(path, "rb") as raw:
        fh = _Tell(raw)
        reader = StreamReader(fh, validate_crcs=validate_crcs, record_size_limit=scan.size)  # type: ignore[arg-type]
        it = reader.records
        while True:
            try:
                record = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - any failure here is damage to the file
                scan.damage = Damage(last_good, scan.size, _reason(exc))
                break
            try:
                out = _take(record, scan, schemas, topics)
            except McapError as exc:  # e.g. a message on a channel never declared
                scan.damage = Damage(last_good, scan.size, _reason(exc))
                break
            last_good = fh.pos
            if out is not None:
                yield out
    if scan.damage is not None:
        yield from _resume(path, scan, schemas, topics)


def _reason(exc: Exception) -> str:
    name = type(exc).__name__
    text = str(exc) or "unexpected end of file"
    if name == "EndOfFile":
        text = "unexpected end of file (truncated)"
    return f"{name}: {text}" if name not in text else text


def _take(record: Any, scan: Scan, schemas: dict[int, Schema], topics: set[str] | None):
    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        schema = schemas.get(record.schema_id)
        scan.channels[record.id] = ChannelInfo(
            record.id,
            record.topic,
            record.message_encoding,
            schema.name if schema else None,
            schema.encoding if schema else None,
            record.schema_id,
        )
    elif isinstance(record, Message):
        info = scan.channels.get(record.channel_id)
        if info is None:
            raise McapError(f"message on unknown channel id {record.channel_id}")
        scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
        if topics is None or info.topic in topics:
            return info, schemas.get(info.schema_id), record
    elif isinstance(record, Metadata):
        scan.add_metadata(record.name, record.metadata)
    return None


def _resume(path: str, scan: Scan, schemas: dict[int, Schema], topics: set[str] | None):
    """After damage: read the whole chunks the summary's chunk index lists beyond it."""
    summary = _summary(path)
    if summary is None:
        return
    if summary.statistics is not None:
        scan.expected_counts = dict(summary.statistics.channel_message_counts)
    for sid, s in summary.schemas.items():
        schemas.setdefault(sid, s)
    for cid, ch in summary.channels.items():
        if cid not in scan.channels:
            s = schemas.get(ch.schema_id)
            scan.channels[cid] = ChannelInfo(
                cid,
                ch.topic,
                ch.message_encoding,
                s.name if s else None,
                s.encoding if s else None,
                ch.schema_id,
            )
    damage = scan.damage
    assert damage is not None
    later = sorted(
        (ci for ci in summary.chunk_indexes if ci.chunk_start_offset >= damage.offset),
        key=lambda ci: ci.chunk_start_offset,
    )
    with open(path, "rb") as fh:
        for ci in later:
            try:
                fh.seek(ci.chunk_start_offset)
                chunk = next(
                    StreamReader(
                        fh, skip_magic=True, emit_chunks=True, record_size_limit=scan.size
                    ).records
                )
                if not isinstance(chunk, Chunk):
                    raise McapError("chunk index does not point at a chunk")
                records = breakup_chunk(chunk, validate_crc=True)
            except Exception:  # noqa: BLE001 - this chunk is lost too
                damage.lost_chunks += 1
                continue
            damage.resumed_chunks += 1
            for record in records:
                try:
                    out = _take(record, scan, schemas, topics)
                except McapError:
                    continue
                if out is not None:
                    yield out
