"""rosbag2 directories and ROS 1 bags, walked as the MCAP walk walks an MCAP file.

Which format a recording is comes from its first bytes (a directory: its ``metadata.yaml``).
The walks here yield the same (channel, schema, message) triples as ``reader.walk`` and fill
the same ``Scan``, so the ingest downstream does not care where a recording came from:

- rosbag2 with ``sqlite3`` storage: each ``.db3`` file of ``metadata.yaml`` read with
  ``rosbags.rosbag2.Reader``, one after the other (so that damage in one costs only the rest of
  that file); messages decoded with a ``rosbags`` typestore;
- rosbag2 with ``mcap`` storage: each ``.mcap`` file through the MCAP walk (CRC-checked,
  damage-tolerant); messages decoded as MCAP's ROS 2 channels are;
- ROS 1 ``.bag``: ``rosbags.rosbag1.Reader`` (it needs the bag's index: a recording that was not
  closed has none, and ``rosbag reindex`` writes it).

Types come from the bag's own message definitions where it has them (ROS 1 bags always do,
rosbag2 since Iron), else from rosbags' store of the standard types of the bag's ROS distro.
Trip facts come from rosbag2's ``custom_data``: keys ``field_trip.<fact>`` (e.g.
``ros2 bag record --custom-data field_trip.cultivar=ducati``).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path, PurePath
from typing import Any

from mcap.records import Schema

from .reader import MAGIC, ChannelInfo, Damage, RecordingError, Scan

FORMATS = (
    "MCAP files (.mcap), rosbag2 directories (metadata.yaml with sqlite3 .db3 or .mcap storage) "
    "and ROS 1 bags (.bag, version 2.0)"
)
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
ROSBAG2_METADATA = "metadata.yaml"
TRIP_PREFIX = "field_trip."  # custom_data keys of the trip facts
_PART_IDS = 1 << 32  # channel and schema ids of storage file i are offset by i * _PART_IDS


def recording_format(path: str) -> str:
    """'mcap', 'rosbag2' or 'rosbag1'; RecordingError naming the file and the formats read
    when it is none of them (or empty, or unreadable)."""
    p = Path(path)
    if p.is_dir():
        if (p / ROSBAG2_METADATA).is_file():
            return "rosbag2"
        storage = _storage_files(p)
        if storage:
            raise RecordingError(
                f"{path}: a directory with storage files ({', '.join(storage[:3])}) but no "
                f"{ROSBAG2_METADATA}: a rosbag2 recording whose recorder did not close it; "
                f"`ros2 bag reindex {path}` writes it (or give the .mcap files themselves)"
            )
        raise RecordingError(
            f"{path}: a directory without {ROSBAG2_METADATA}, not a rosbag2 recording "
            f"(supported: {FORMATS})"
        )
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            head = fh.read(len(SQLITE_MAGIC))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc}") from exc
    if size == 0:
        raise RecordingError(f"{path}: empty file (0 bytes), not a recording")
    if head.startswith(MAGIC):
        return "mcap"
    if head.startswith(ROS1_MAGIC):
        return "rosbag1"
    if head.startswith(b"#ROSBAG V"):
        version = head[len(b"#ROSBAG V") :].split(b"\n")[0].decode("ascii", "replace")
        raise RecordingError(
            f"{path}: ROS 1 bag version {version}, not 2.0: only version 2.0 bags (ROS 1 since "
            "2010) are read"
        )
    if head.startswith(SQLITE_MAGIC):
        raise RecordingError(
            f"{path}: a rosbag2 sqlite3 storage file: give its directory (with "
            f"{ROSBAG2_METADATA}); `ros2 bag reindex DIR` writes a missing one"
        )
    raise RecordingError(
        f"{path}: not an MCAP file, rosbag2 directory or ROS 1 bag (it starts with "
        f"{head[:8]!r}, an MCAP file with {MAGIC!r}); supported: {FORMATS}"
    )


def _storage_files(folder: Path) -> list[str]:
    """The names of the rosbag2 storage files (.db3, .mcap: any case) in `folder`, sorted."""
    return sorted(x.name for x in folder.iterdir() if x.suffix.lower() in (".db3", ".mcap"))


def check_recording_path(path: str | Path) -> None:
    """RecordingError unless `path` is a regular file or a rosbag2 directory: a FIFO would block
    its reader for ever, and a dangling link or a folder named like a recording has nothing to
    read; each is then one failed recording, and the others go on."""
    p = Path(path)
    if p.is_file() or (p.is_dir() and (p / ROSBAG2_METADATA).is_file()):
        return
    if p.is_dir() and _storage_files(p):
        # a rosbag2 directory whose recorder was killed before metadata.yaml: hashed, so that
        # its failure (`recording_format` says why) gets an ingest_errors row
        return
    if p.is_symlink() and not p.exists():
        what = "a dangling symbolic link"
    elif p.is_dir():
        what = f"a directory without {ROSBAG2_METADATA}, so not a rosbag2 recording"
    elif not p.exists():
        what = "no such file"
    else:
        what = "not a regular file (a FIFO, socket or device)"
    raise RecordingError(f"{path}: {what}: not read")


def recording_sha256(path: str) -> str:
    """The content hash of a recording: its file's sha256; for a rosbag2 directory, a sha256 of
    the names and bytes of every file in it (metadata.yaml and the storage files).
    RecordingError for what is neither (`check_recording_path`)."""
    check_recording_path(path)
    p = Path(path)
    if not p.is_dir():
        from ..hashing import file_sha256

        return file_sha256(path)
    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def recording_size(path: str) -> int:
    p = Path(path)
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return os.path.getsize(path)


@dataclass(frozen=True)
class BagSchema:
    """What the rosbags decoder factory (``reader.RosbagsDecoderFactory``) needs of a type."""

    id: int
    name: str  # the message type, e.g. sensor_msgs/msg/Image
    typestore: Any
    error: str | None = None  # why the type cannot be decoded
    encoding: str = "rosbags"
    data: bytes = b""


@dataclass(frozen=True)
class BagMessage:
    channel_id: int
    log_time: int
    data: bytes


def _damage(scan: Scan, where: str, reason: str, resumed: bool = False) -> None:
    """Record damage: the first one is the recording's, later ones add to its reason."""
    if scan.damage is None:
        scan.damage = Damage(0, scan.size, reason, where=where, resumed_what="storage file(s)")
    else:
        scan.damage.reason += f"; also {where}: {reason}"
    if resumed:
        scan.damage.resumed_chunks += 1


# -- rosbag2 ---------------------------------------------------------------------------------


@dataclass
class Rosbag2Layout:
    storage: str  # sqlite3 | mcap
    files: list[Path]
    compression_mode: str | None  # file | message | None
    topic_counts: dict[str, int] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str | None = None


def rosbag2_layout(path: str) -> Rosbag2Layout:
    """A rosbag2 directory's metadata.yaml: storage, files, compression, message counts."""
    from ruamel.yaml import YAML  # rosbags' YAML library

    meta_path = Path(path) / ROSBAG2_METADATA
    try:
        doc = YAML(typ="safe").load(meta_path.read_text())
        info = doc["rosbag2_bagfile_information"]
        storage = str(info["storage_identifier"])
        files = [Path(path) / PurePath(f).name for f in info["relative_file_paths"]]
        mode = str(info.get("compression_mode") or "").lower() or None
        fmt = str(info.get("compression_format") or "").lower() or None
        counts: dict[str, int] = {}
        for t in info.get("topics_with_message_count") or []:
            name = t["topic_metadata"]["name"]
            counts[name] = counts.get(name, 0) + int(t["message_count"])
        custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
        distro = info.get("ros_distro")
    except OSError as exc:
        raise RecordingError(f"{meta_path}: cannot read: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - YAML errors, missing keys, wrong types
        raise RecordingError(
            f"{meta_path}: not a readable rosbag2 metadata file: {type(exc).__name__}: {exc}"
        ) from exc
    if storage not in ("sqlite3", "mcap"):
        raise RecordingError(
            f"{path}: rosbag2 storage {storage!r} is not supported (supported: sqlite3, mcap)"
        )
    if mode == "none":
        mode = None
    if mode not in (None, "file", "message") or (mode and fmt != "zstd"):
        raise RecordingError(
            f"{path}: rosbag2 compression {mode!r} / {fmt!r} is not supported (supported: none, "
            "zstd per file or per message)"
        )
    return Rosbag2Layout(storage, files, mode, counts, custom, str(distro) if distro else None)


def walk_rosbag2(
    path: str,
    scan: Scan,
    topics: set[str] | None,
    walk_mcap: Callable[..., Iterator[tuple[ChannelInfo, Any, Any]]],
) -> Iterator[tuple[ChannelInfo, Any, Any]]:
    """Yield (channel, schema, message) of every storage file in turn; damage in one file is
    recorded and the walk goes on with the next. `walk_mcap`: the MCAP walk, for mcap storage."""
    layout = rosbag2_layout(path)
    scan.size = recording_size(path)
    scan.expected_counts = {i: n for i, n in enumerate(layout.topic_counts.values())}
    trip = {
        k[len(TRIP_PREFIX) :]: v for k, v in layout.custom_data.items() if k.startswith(TRIP_PREFIX)
    }
    if trip:
        scan.add_metadata("field_trip", trip)
    with tempfile.TemporaryDirectory(prefix="peduncle-rosbag2-") as tmp:
        for i, f in enumerate(layout.files):
            base = (i + 1) * _PART_IDS
            if not f.is_file():
                _damage(scan, f"storage file {f.name}", "missing")
                continue
            try:
                part = _decompressed(f, Path(tmp)) if layout.compression_mode == "file" else f
            except Exception as exc:  # noqa: BLE001 - a broken zstd file is damage
                _damage(scan, f"storage file {f.name}", f"does not decompress: {exc}")
                continue
            resumed = scan.damage is not None
            if layout.storage == "mcap":
                yield from _mcap_part(part, f, base, scan, topics, walk_mcap, resumed, layout)
            else:
                yield from _sqlite_part(part, f, base, scan, topics, layout, resumed)
    _unlisted(path, layout, scan)
    _counted(layout, scan)


_STORAGE_NAMES = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")


def _unlisted(path: str, layout: Rosbag2Layout, scan: Scan) -> None:
    """Storage files of the directory that metadata.yaml does not list: damage, not read.

    A recorder killed after a split leaves one (its metadata.yaml was written before it, so the
    file's messages are in no count, and it was never closed). Not read: metadata.yaml is what
    the recording says it holds, and the file's place and completeness are unknown (it may as
    well be a stray copy); as damage its frames are counted lost (unknown how many), the ingest
    is reported with an error, and `ros2 bag reindex` then lists it for a full re-ingest."""
    listed = {f.name for f in layout.files}
    stray = sorted(
        x.name
        for x in Path(path).iterdir()
        if x.name.lower().endswith(_STORAGE_NAMES) and x.name not in listed
    )
    if not stray:
        return
    _damage(
        scan,
        f"storage file(s) {', '.join(stray)}",
        f"not listed in {ROSBAG2_METADATA} (relative_file_paths), so not read: their messages "
        "are left out (a recorder killed after a split leaves such a file; "
        f"`ros2 bag reindex {path}` lists it, then ingest the recording again)",
    )
    scan.expected_counts = None  # the unlisted files' messages are in no count


def _counted(layout: Rosbag2Layout, scan: Scan) -> None:
    """After every listed file is read: a non-empty write-ahead log beside a .db3, and messages
    read short of metadata.yaml's counts, are damage (the lost messages counted).

    rosbags opens a database ``immutable``, which reads nothing of its ``-wal`` file: a recorder
    killed (or a power cut) before the checkpoint leaves its last messages there, so they would
    be dropped without a word. Reported, not recovered here: the recording folder is the user's,
    and merging the log writes into it. A .db3 simply holding fewer rows than metadata.yaml
    counts is the same loss with no log to blame. More messages than counted are left alone."""
    read: dict[str, int] = {}
    for cid, n in scan.counts.items():
        topic = scan.channels[cid].topic
        read[topic] = read.get(topic, 0) + n
    missing = {t: n - read.get(t, 0) for t, n in layout.topic_counts.items() if n > read.get(t, 0)}
    total = sum(missing.values())
    short = ", ".join(f"{n} of {t}" for t, n in missing.items())
    wal = _wal_files(layout) if layout.storage == "sqlite3" else []
    if wal:
        cmds = "; ".join(f"`sqlite3 {w.removesuffix('-wal')} 'PRAGMA wal_checkpoint'`" for w in wal)
        _damage(
            scan,
            f"write-ahead log(s) {', '.join(wal)}",
            "holds messages not yet written into the database (a recorder stopped before its "
            "checkpoint), which are not read"
            + (
                f": {total} message(s) short of {ROSBAG2_METADATA}'s counts ({short})"
                if missing
                else " (how many is unknown)"
            )
            + "; opening the database read-write with sqlite3 merges the log into it: in the "
            f"recording folder (or a copy of it, the -wal file beside its .db3) run {cmds}, "
            "then ingest the recording again",
        )
        if not missing:
            scan.expected_counts = None  # the log's messages may be in no count
    elif missing and scan.damage is None:
        _damage(
            scan,
            "storage file(s) " + ", ".join(f.name for f in layout.files),
            f"{total} message(s) fewer than {ROSBAG2_METADATA} counts ({short}): missing from "
            "the storage files",
        )
    if missing and scan.expected_counts is not None:
        # per topic: what was read plus what is missing (a topic read beyond its count, or
        # one metadata.yaml does not list, hides no loss elsewhere)
        expected = dict(read)
        for t, n in missing.items():
            expected[t] = read.get(t, 0) + n
        scan.expected_counts = dict(enumerate(expected.values()))


def _wal_files(layout: Rosbag2Layout) -> list[str]:
    """The non-empty ``-wal`` files beside the listed sqlite3 storage files."""
    found = []
    for f in layout.files:
        for name in dict.fromkeys((f.name + "-wal", f.name.removesuffix(".zstd") + "-wal")):
            w = f.with_name(name)
            try:
                if w.is_file() and w.stat().st_size > 0:
                    found.append(name)
            except OSError:
                continue
    return found


def _decompressed(f: Path, tmp: Path) -> Path:
    import zstandard

    out = tmp / f.name.removesuffix(".zstd")
    with open(f, "rb") as src, open(out, "wb") as dst:
        zstandard.ZstdDecompressor().copy_stream(src, dst)
    return out


def _mcap_part(part, f, base, scan, topics, walk_mcap, resumed, layout):
    """One mcap storage file through the MCAP walk, its ids offset by `base` (the decoders
    cache by channel and schema id, which every file numbers from 1)."""
    sub = Scan(str(part))
    schemas: dict[int, Schema | None] = {}
    unpack = _Unpacker(f) if layout.compression_mode == "message" else None
    try:
        for channel, schema, message in walk_mcap(str(part), sub, topics):
            info = _mcap_channel(scan, base, channel)
            if unpack is not None:
                data = unpack(message.data, info, message.log_time)
                if data is None:
                    continue
                message = replace(message, data=data)
            if channel.schema_id not in schemas:
                schemas[channel.schema_id] = (
                    Schema(
                        id=base + schema.id,
                        data=schema.data,
                        encoding=schema.encoding,
                        name=schema.name,
                    )
                    if schema is not None
                    else None
                )
            yield info, schemas[channel.schema_id], message
    except RecordingError as exc:  # not an MCAP file at all
        _damage(scan, f"storage file {f.name}", str(exc))
        return
    for ch in sub.channels.values():
        _mcap_channel(scan, base, ch)
    for cid, n in sub.counts.items():
        scan.counts[base + cid] = scan.counts.get(base + cid, 0) + n
    for name, record in sub.metadata.items():  # a value another file disagrees on is a conflict
        scan.add_metadata(name, record)
        for key, values in sub.metadata_conflicts.get(name, {}).items():
            for value in values[1:]:
                scan.add_metadata(name, {key: value})
    if resumed and sub.messages_read:
        scan.damage.resumed_chunks += 1
    if sub.damage is not None:
        _damage(scan, f"in storage file {f.name}", sub.damage.describe())
    if unpack is not None:
        unpack.report(scan)


def _mcap_channel(scan: Scan, base: int, ch: ChannelInfo) -> ChannelInfo:
    info = scan.channels.get(base + ch.id)
    if info is None:
        info = scan.channels[base + ch.id] = ChannelInfo(
            base + ch.id,
            ch.topic,
            ch.message_encoding,
            ch.schema_name,
            ch.schema_encoding,
            base + ch.schema_id,
        )
    return info


def _sqlite_part(part, f, base, scan, topics, layout, resumed):
    from rosbags.rosbag2 import Reader

    where = f"in storage file {f.name}"
    try:
        reader = Reader(part)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - an unreadable database is damage
        _damage(scan, where, f"cannot be opened: {exc}")
        return
    n = 0
    last = None
    try:
        store, errors = typestore(reader.connections, ros1=False, distro=layout.ros_distro)
        channels = {}
        for c in reader.connections:
            cid = base + c.id
            schema = BagSchema(cid, c.msgtype, store, errors.get(c.msgtype))
            channels[c.id] = (_channel(scan, cid, c.topic, "cdr", c.msgtype), schema)
        unpack = _Unpacker(f) if layout.compression_mode == "message" else None
        for conn, stamp, data in reader.messages():
            info, schema = channels[conn.id]
            scan.counts[info.id] = scan.counts.get(info.id, 0) + 1
            n += 1
            last = stamp
            if topics is not None and info.topic not in topics:
                continue
            if unpack is not None:
                data = unpack(data, info, stamp)
                if data is None:
                    continue
            yield info, schema, BagMessage(info.id, stamp, bytes(data))
        if resumed and n:
            scan.damage.resumed_chunks += 1
        if unpack is not None:
            unpack.report(scan)
    except Exception as exc:  # noqa: BLE001 - a corrupt page ends this file, not the walk
        at = f" after {n} message(s) (log time {last} ns)" if n else ""
        _damage(scan, where + at, f"{type(exc).__name__}: {exc}")
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a damaged database
            pass


class _Unpacker:
    """rosbag2's ``compression_mode: message``: each message's data is one zstd frame (in
    either storage). A message that does not decompress is left out and counted lost, and the
    storage file's damage names how many, the first one's topic and log time, and why."""

    def __init__(self, f: Path) -> None:
        import zstandard

        self.f, self.zstd = f, zstandard.ZstdDecompressor()
        self.failed: dict[int, int] = {}  # channel id -> messages left out
        self.first = ""

    def __call__(self, data: bytes, info: ChannelInfo, log_time: int) -> bytes | None:
        try:
            try:
                return self.zstd.decompress(data)
            except Exception as exc:  # noqa: BLE001 - a frame without its size: streamed
                if "content size" not in str(exc):
                    raise
                obj = self.zstd.decompressobj()
                out = obj.decompress(data)
                if not obj.eof:
                    raise ValueError("the zstd frame is cut short") from None
                return out
        except Exception as exc:  # noqa: BLE001 - any failure: the message is damaged
            self.failed[info.id] = self.failed.get(info.id, 0) + 1
            self.first = self.first or f"the first on {info.topic} at log time {log_time} ns: {exc}"
            return None

    def report(self, scan: Scan) -> None:
        if not self.failed:
            return
        for cid, k in self.failed.items():  # read, but lost: not in the counts of those read
            scan.counts[cid] = scan.counts.get(cid, 0) - k
        _damage(
            scan,
            f"in storage file {self.f.name}",
            f"{sum(self.failed.values())} message(s) do not decompress (zstd, rosbag2 "
            f"compression_mode message), left out ({self.first})",
        )


def _channel(scan: Scan, cid: int, topic: str, encoding: str, msgtype: str) -> ChannelInfo:
    info = scan.channels.get(cid)
    if info is None:
        info = scan.channels[cid] = ChannelInfo(cid, topic, encoding, msgtype, "rosbags", cid)
    return info


# -- ROS 1 -----------------------------------------------------------------------------------


def walk_rosbag1(
    path: str, scan: Scan, topics: set[str] | None = None
) -> Iterator[tuple[ChannelInfo, BagSchema, BagMessage]]:
    """Yield (channel, schema, message) of a ROS 1 bag in time order; damage ends the walk."""
    from rosbags.rosbag1 import Reader

    scan.size = recording_size(path)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags' ReaderError and I/O errors
        text = str(exc)
        if path.lower().endswith(".bag.active"):  # rosbag record's name until it closes the bag
            raise RecordingError(
                f"{path}: a ROS 1 bag its recorder has not closed (.bag.active: still recording, "
                f"or killed): not read; once no recorder writes it, `rosbag reindex` it and "
                f"rename it to .bag ({type(exc).__name__}: {text})"
            ) from exc
        if "not indexed" in text:
            raise RecordingError(
                f"{path}: ROS 1 bag without an index (a recording that was not closed, often "
                "left as .bag.active): `rosbag reindex` writes it"
            ) from exc
        raise RecordingError(
            f"{path}: ROS 1 bag cannot be read ({type(exc).__name__}: {text}); a bag cut short "
            "loses its index at the end: `rosbag reindex` rebuilds it from what is left"
        ) from exc
    n = 0
    last = None
    try:
        store, errors = typestore(reader.connections, ros1=True)
        channels = {}
        for c in reader.connections:
            schema = BagSchema(c.id, c.msgtype, store, errors.get(c.msgtype))
            channels[c.id] = (_channel(scan, c.id, c.topic, "ros1", c.msgtype), schema)
        scan.expected_counts = {c.id: c.msgcount for c in reader.connections}
        for conn, stamp, data in reader.messages():
            info, schema = channels[conn.id]
            scan.counts[info.id] = scan.counts.get(info.id, 0) + 1
            n += 1
            last = stamp
            if topics is None or info.topic in topics:
                yield info, schema, BagMessage(info.id, stamp, bytes(data))
    except Exception as exc:  # noqa: BLE001 - a corrupt chunk ends the walk
        at = f"after {n} message(s) (log time {last} ns)" if n else "at the first message"
        _damage(scan, at, f"{type(exc).__name__}: {exc}")
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001, S110 - closing a damaged bag
            pass


# -- types -----------------------------------------------------------------------------------


@lru_cache(maxsize=4)
def _default_store(name: str):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores(name))


def _store_name(ros1: bool, distro: str | None) -> str:
    from rosbags.typesys import Stores

    if ros1:
        return Stores.ROS1_NOETIC.value
    wanted = f"ros2_{distro}".lower() if distro else ""
    return wanted if wanted in {s.value for s in Stores} else Stores.LATEST.value


def typestore(connections, ros1: bool, distro: str | None = None) -> tuple[Any, dict[str, str]]:
    """A typestore of the connections' types: the bag's own definitions where it has them,
    else the standard ones; and msgtype -> why it cannot be decoded, for the ones it cannot."""
    from rosbags.interfaces import MessageDefinitionFormat, Nodetype
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    types: dict = {}
    errors: dict[str, str] = {}
    for c in connections:
        if c.msgdef.format == MessageDefinitionFormat.NONE or c.msgtype in types:
            continue
        try:
            if c.msgdef.format == MessageDefinitionFormat.MSG:
                types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
            else:
                sep = "=" * 80 + "\n"
                for part in c.msgdef.data.split(sep):
                    if part.strip():
                        types.update(get_types_from_idl(part.split("\n", 1)[-1]))
        except Exception as exc:  # noqa: BLE001 - a broken definition fails its topic only
            errors[c.msgtype] = f"its message definition does not parse: {exc}"
    default = _default_store(_store_name(ros1, distro))
    todo = [c.msgtype for c in connections]
    while todo:  # the standard types the bag's definitions lack, with what they refer to
        name = todo.pop()
        if name not in types:
            if name not in default.fielddefs:
                continue
            types[name] = default.fielddefs[name]
        for _, (kind, desc) in types[name][1]:
            if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                kind, desc = desc[0]
            if kind == Nodetype.NAME and desc not in types:
                todo.append(desc)
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(types)
    except Exception as exc:  # noqa: BLE001 - conflicting definitions: nothing decodes
        return store, {c.msgtype: f"its types do not load: {exc}" for c in connections}
    for c in connections:
        if c.msgtype not in store.fielddefs and c.msgtype not in errors:
            errors[c.msgtype] = (
                "no message definition in the bag, and not one of the standard types"
            )
    return store, errors
