"""Ingest: field recordings (MCAP) and annotations into the frames dataset.

``ingest_recording`` reads one recording in two walks over the file:

1. *plan*: decode every camera-related message's header (stamps, encodings, sizes), the
   calibrations, the transforms and the ``field_trip`` metadata; pick the colour / depth /
   calibration streams; pair colour and depth by stamp; decide each frame's calibration, pose
   and annotation; check everything that can be checked without pixels;
2. *encode*: walk again, decode only the messages that are part of a pair, and encode each
   frame (PNG colour, 16-bit PNG depth) on a small thread pool (OpenCV releases the GIL) while
   the reader goes on; rows stream into a temporary Parquet file that replaces the recording's
   part in one rename.

Memory is bounded by the messages waiting for their partner, not by the recording's length.
Problems with single frames are returned as rows of the ``ingest_errors`` dataset; problems with
the recording as a whole raise ``RecordingError``; with ``strict`` any problem raises and nothing
is written.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .annotations import LabelMapping
from .config import AnnotationConfig, IngestConfig
from .recording import decode as D
from .recording.pairing import CalibrationLookup, Pairing, TransformTree, pair_by_stamp
from .recording.reader import Decoders, RecordingError, Scan, walk
from .recording.streams import Streams, TopicInfo, select_streams
from .storage import Storage, check_partition_value

TRIP_METADATA = "field_trip"
FRAMES = "frames"
ERRORS = "ingest_errors"
PNG_COMPRESSION = 1  # fast: the encode is the ingest's bottleneck; PNG level 1 is ~2x level 3
_BATCH_ROWS = 16


@dataclass(frozen=True)
class IngestOptions:
    ingest: IngestConfig = field(default_factory=IngestConfig)
    annotations: str | None = None  # directory: <stem>/<stamp_ns>.png
    cultivar: str | None = None  # overrides of the recording's field_trip metadata
    site: str | None = None
    trip: str | None = None
    date: str | None = None
    robot: str | None = None
    strict: bool = False
    workers: int = 0  # encoder threads; 0: one per core
    png_compression: int = PNG_COMPRESSION

    @property
    def threads(self) -> int:
        if self.workers:
            return self.workers
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not on Linux
            return max(1, os.cpu_count() or 1)


@dataclass
class IngestSummary:
    file: str
    recording: str
    sha256: str | None = None
    status: str = "ok"  # ok | failed
    error: str | None = None
    cultivar: str | None = None
    site: str | None = None
    trip: str | None = None
    topics: dict[str, str] = field(default_factory=dict)
    colour_messages: int = 0
    depth_messages: int = 0
    calibration_messages: int = 0
    paired: int = 0
    unpaired_colour: int = 0
    unpaired_depth: int = 0
    frames: int = 0  # rows written
    skipped: int = 0  # paired frames not written (errors)
    errors: int = 0  # rows of ingest_errors
    labelled: int = 0
    annotations_unmatched: int = 0
    nonfinite_depth_px: int = 0
    out_of_range_depth_px: int = 0  # 32FC1 depth below 0 (set to 0) or beyond 65.535 m (clipped)
    calibration_after: int = 0  # frames whose only calibrations come after them
    messages_lost: int | None = 0  # None: lost to damage, count unknown
    damage: str | None = None
    bytes: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _Problem:
    level: str  # recording | frame | labels | damage
    reason: str
    topic: str | None = None
    stamp_ns: int | None = None
    log_time_ns: int | None = None


@dataclass
class _Job:
    """One frame to encode: everything but the pixels is decided in the plan."""

    index: int
    colour_topic: str
    colour_ordinal: int
    depth_ordinal: int
    stamp_ns: int
    depth_stamp_ns: int
    frame_id: str
    calibration: D.Calibration
    pose: Any
    labels_path: str | None
    calibration_precedes: bool = True  # False: only later calibrations exist
    colour: D.ImageMsg | None = None
    depth: D.ImageMsg | None = None


# --------------------------------------------------------------------------- helpers


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def png_params(level: int = PNG_COMPRESSION) -> list[int]:
    """cv2.imencode PNG parameters: zlib level `level` with the RLE strategy and the SUB row
    filter (measured here on 640x480 frames: about 2x faster than libpng's default adaptive
    filtering at the same level, and smaller)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if hasattr(cv2, "IMWRITE_PNG_STRATEGY_RLE"):
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER_SUB"):
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    return params


def encode_png(image: np.ndarray, level: int = PNG_COMPRESSION) -> bytes:
    ok, buf = cv2.imencode(".png", image, png_params(level))
    if not ok:
        raise D.FrameError("PNG encoding failed")
    return buf.tobytes()


def trip_facts(path: str, metadata: dict[str, dict[str, str]], opts: IngestOptions) -> dict:
    """cultivar, site, trip, date, robot: command line first, then the field_trip record."""
    meta = metadata.get(TRIP_METADATA, {})

    def pick(name: str) -> str | None:
        value = getattr(opts, name) or meta.get(name)
        return str(value).strip() or None if value is not None else None

    facts = {k: pick(k) for k in ("cultivar", "site", "trip", "date", "robot")}
    facts["trip"] = facts["trip"] or facts["date"]
    have = f"metadata records: {sorted(metadata) or 'none'}"
    for name in ("cultivar", "trip"):
        if not facts[name]:
            raise RecordingError(
                f"{path}: no {name}: the recording's {TRIP_METADATA!r} metadata has none "
                f"({have}); give --{name}" + (" (or --date)" if name == "trip" else "")
            )
        try:
            check_partition_value(name, facts[name])
        except ValueError as exc:
            raise RecordingError(f"{path}: {exc}") from exc
    known = opts.ingest.cultivars
    if known and facts["cultivar"] not in known:
        raise RecordingError(
            f"{path}: unknown cultivar {facts['cultivar']!r} (known: {', '.join(known)}); "
            "give --cultivar, or add it to ingest.cultivars "
            f"(--set 'ingest.cultivars=[{', '.join(repr(c) for c in known)}, ...]')"
        )
    return facts


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given, directories as the .mcap files under them (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.rglob("*.mcap"))
            if not found:
                raise FileNotFoundError(f"{p}: no .mcap files in this directory")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or directory")
    seen: set[Path] = set()
    return [p for p in out if not (p.resolve() in seen or seen.add(p.resolve()))]


# --------------------------------------------------------------------------- plan


@dataclass
class _Plan:
    streams: Streams
    facts: dict
    jobs: list[_Job]
    problems: list[_Problem]
    # (topic, ordinal) -> (job, colour|depth, log time, stamp): walk 2 checks it met the
    # message walk 1 planned with
    by_ordinal: dict[tuple[str, int], tuple[int, str, int, int]]
    pairing: Pairing
    counts: tuple[int, int, int]  # colour, depth, calibration messages


def _scan_headers(path: str, scan: Scan, problems: list[_Problem], max_pixels: int):
    """Walk 1: per-topic image headers, calibrations, transforms."""
    decoders = Decoders()
    topics: dict[str, TopicInfo] = {}
    images: dict[str, list[tuple[int, D.ImageMsg | None, int]]] = {}  # (ordinal, meta, log)
    calibrations: dict[str, list[D.Calibration]] = {}
    transforms: list[D.Transform] = []
    ordinals: Counter = Counter()
    for channel, schema, message in walk(path, scan):
        info = topics.get(channel.topic)
        if info is None:
            info = topics[channel.topic] = TopicInfo(
                channel.topic,
                channel.schema_name,
                channel.message_encoding,
                D.schema_role(channel.schema_name),
            )
        info.messages += 1
        ordinal = ordinals[channel.topic]
        ordinals[channel.topic] += 1
        if info.role is None:
            continue
        try:
            decoder = decoders.decoder(channel, schema)
        except RecordingError as exc:
            info.decode_error = str(exc)
            continue
        msg = None
        try:
            msg = decoder(message.data)
            if info.role in ("image", "compressed"):
                img = D.image_msg(msg, compressed=info.role == "compressed")
                kind = D.image_kind(img)
                info.kinds[kind] += 1
                info.encodings[img.encoding or "?"] += 1
                if not img.compressed and kind != "unknown":
                    D.check_raw(img, kind, max_pixels)
                elif img.compressed:
                    D.check_encoded(img.data, img.label, max_pixels)
                img.data = b""  # the pixels are read again in walk 2
                images.setdefault(channel.topic, []).append((ordinal, img, message.log_time))
            elif info.role == "calibration":
                calibrations.setdefault(channel.topic, []).append(D.calibration(msg))
            else:
                transforms += D.transforms(msg, channel.schema_name or "")
        except Exception as exc:  # noqa: BLE001 - one bad message is one problem
            reason = str(exc) if isinstance(exc, D.FrameError) else f"does not decode: {exc}"
            stamp = None
            if info.role in ("image", "compressed"):
                images.setdefault(channel.topic, []).append((ordinal, None, message.log_time))
                stamp = _try_stamp(msg) if msg is not None else None
            problems.append(
                _Problem(
                    "frame", f"{channel.topic}: {reason}", channel.topic, stamp, message.log_time
                )
            )
    return topics, images, calibrations, transforms


def _try_stamp(msg: Any) -> int | None:
    try:
        return D._header_stamp(msg)[0]
    except Exception:  # noqa: BLE001
        return None


def _plan(path: str, opts: IngestOptions, scan: Scan, annotations: dict[int, str]) -> _Plan:
    problems: list[_Problem] = []
    topics, images, calibrations, transforms = _scan_headers(
        path, scan, problems, opts.ingest.max_image_pixels
    )
    if scan.damage is not None:
        lost = scan.messages_lost
        problems.append(
            _Problem(
                "damage",
                scan.damage.describe()
                + (
                    f"; {lost} message(s) lost"
                    if lost is not None
                    else "; the count of lost messages is unknown (no intact summary)"
                ),
            )
        )
    if scan.messages_read == 0:
        extra = f" ({scan.damage.describe()})" if scan.damage else ""
        raise RecordingError(f"{path}: empty recording: no messages{extra}")
    streams = select_streams(path, topics, opts.ingest)
    facts = trip_facts(path, scan.metadata, opts)

    colour = _usable(images.get(streams.colour, []), streams.colour, "colour", problems)
    depth = _usable(images.get(streams.depth, []), streams.depth, "depth", problems)
    colour = _dedupe(colour, streams.colour, problems)
    depth = _dedupe(depth, streams.depth, problems)
    calib = CalibrationLookup(calibrations.get(streams.calibration, []))
    if not len(calib):
        raise RecordingError(
            f"{path}: calibration topic {streams.calibration} has no usable message"
        )
    tree = TransformTree(transforms)
    pairing = pair_by_stamp(
        [m.stamp_ns for _, m, _ in colour],
        [m.stamp_ns for _, m, _ in depth],
        opts.ingest.pair_tolerance_ns,
    )
    jobs: list[_Job] = []
    by_ordinal: dict[tuple[str, int], tuple[int, str, int, int]] = {}
    for ci, di in pairing.pairs:
        (co, cm, clog), (do, dm, dlog) = colour[ci], depth[di]
        reason = None
        if not cm.compressed and (cm.width, cm.height) != (dm.width, dm.height):
            reason = f"colour is {cm.width}x{cm.height} but depth is {dm.width}x{dm.height}"
        cal, preceding = calib.at(cm.stamp_ns)
        if (
            reason is None
            and not cm.compressed
            and cal.width
            and cal.height
            and ((cal.width, cal.height) != (cm.width, cm.height))
        ):
            reason = (
                f"calibration is for {cal.width}x{cal.height} but colour is {cm.width}x{cm.height}"
            )
        if reason is not None:
            problems.append(_Problem("frame", reason, streams.colour, cm.stamp_ns))
            continue
        try:
            pose = tree.pose(cm.frame_id, cm.stamp_ns) if tree and cm.frame_id else None
        except D.FrameError as exc:
            problems.append(_Problem("frame", f"camera transform: {exc}", None, cm.stamp_ns))
            pose = None
        job = _Job(
            len(jobs),
            streams.colour,
            co,
            do,
            cm.stamp_ns,
            dm.stamp_ns,
            cm.frame_id,
            cal,
            pose,
            annotations.get(cm.stamp_ns),
            preceding,
        )
        by_ordinal[(streams.colour, co)] = (job.index, "colour", clog, cm.stamp_ns)
        by_ordinal[(streams.depth, do)] = (job.index, "depth", dlog, dm.stamp_ns)
        jobs.append(job)
    counts = (
        len(images.get(streams.colour, [])),
        len(images.get(streams.depth, [])),
        topics[streams.calibration].messages,
    )
    return _Plan(streams, facts, jobs, problems, by_ordinal, pairing, counts)


def _usable(items, topic: str, kind: str, problems: list[_Problem]):
    """Messages of a chosen stream that decoded and carry an encoding of its kind."""
    table = D.COLOUR_ENCODINGS if kind == "colour" else D.DEPTH_ENCODINGS
    out = []
    for o, m, lt in items:
        if m is None:
            continue  # already a problem: it did not decode
        if (m.compressed and kind == "depth") or (not m.compressed and m.encoding not in table):
            what = f"{m.encoding!r}" + (" (compressed)" if m.compressed else "")
            problems.append(
                _Problem(
                    "frame",
                    f"{topic}: unknown {kind} encoding {what} (supported: {', '.join(table)})",
                    topic,
                    m.stamp_ns,
                    lt,
                )
            )
            continue
        out.append((o, m, lt))
    return out


def _dedupe(items, topic: str, problems: list[_Problem]):
    seen: set[int] = set()
    out = []
    for item in items:
        stamp = item[1].stamp_ns
        if stamp in seen:
            problems.append(
                _Problem(
                    "frame",
                    f"{topic}: duplicate stamp {stamp}: kept the first message in the file",
                    topic,
                    stamp,
                    item[2],
                )
            )
            continue
        seen.add(stamp)
        out.append(item)
    return out


def _annotation_index(opts: IngestOptions, stem: str) -> dict[int, str]:
    if not opts.annotations:
        return {}
    directory = Path(opts.annotations) / stem
    if not directory.is_dir():
        return {}
    out = {}
    for p in directory.glob("*.png"):
        try:
            out[int(p.stem)] = str(p)
        except ValueError:
            continue
    return out


# --------------------------------------------------------------------------- encode


def _labels(path: str, width: int, height: int) -> bytes:
    data = Path(path).read_bytes()
    claimed = D.encoded_size(data)
    if claimed is None or data[:8] != b"\x89PNG\r\n\x1a\n":
        raise D.FrameError(f"annotation {path} is not a PNG image")
    if claimed != (width, height):  # before decoding: a mask is never larger than its frame
        raise D.FrameError(
            f"annotation {path} is {claimed[0]}x{claimed[1]}, the frame {width}x{height}"
        )
    mask = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise D.FrameError(f"annotation {path} is not a readable image")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise D.FrameError(f"annotation {path} is not a single-channel 8-bit mask")
    if mask.shape != (height, width):
        raise D.FrameError(
            f"annotation {path} is {mask.shape[1]}x{mask.shape[0]}, the frame {width}x{height}"
        )
    bad = np.setdiff1d(np.unique(mask), [0, 1, 2])
    if bad.size:
        raise D.FrameError(f"annotation {path} has values {bad.tolist()[:5]} besides 0/1/2")
    return data


def _encode(job: _Job, level: int, max_pixels: int) -> tuple[dict | None, list[_Problem]]:
    """Pixels -> one frames row (or None) and the problems met; drops the job's pixels."""
    try:
        return _encode_pixels(job, level, max_pixels)
    finally:
        job.colour = job.depth = None  # the plan keeps its jobs: not their images


def _encode_pixels(job: _Job, level: int, max_pixels: int) -> tuple[dict | None, list[_Problem]]:
    problems: list[_Problem] = []
    try:
        c = job.colour
        if c.compressed:
            fmt, width, height = D.decode_compressed(c, max_pixels)
            colour_bytes = c.data
            cal = job.calibration
            if cal.width and cal.height and (cal.width, cal.height) != (width, height):
                raise D.FrameError(
                    f"calibration is for {cal.width}x{cal.height} but colour is {width}x{height}"
                )
        else:
            arr = D.colour_array(c, max_pixels)
            height, width = arr.shape[:2]
            colour_bytes, fmt = encode_png(arr, level), "png"
        if (job.depth.width, job.depth.height) != (width, height):
            raise D.FrameError(
                f"colour is {width}x{height} but depth is {job.depth.width}x{job.depth.height}"
            )
        depth, nonfinite, out_of_range = D.depth_mm_counted(job.depth, max_pixels)
        depth_bytes = encode_png(depth, level)
    except D.FrameError as exc:
        return None, [_Problem("frame", str(exc), job.colour_topic, job.stamp_ns)]
    labels = None
    if job.labels_path:
        try:
            labels = _labels(job.labels_path, width, height)
        except (D.FrameError, OSError) as exc:
            problems.append(_Problem("labels", str(exc), None, job.stamp_ns))
    cal, pose = job.calibration, job.pose
    row = {
        "stamp_ns": job.stamp_ns,
        "depth_stamp_ns": job.depth_stamp_ns,
        "frame_id": job.frame_id or None,
        "width": width,
        "height": height,
        "fx": cal.fx,
        "fy": cal.fy,
        "cx": cal.cx,
        "cy": cal.cy,
        "distortion_model": cal.distortion_model or None,
        "distortion": list(cal.distortion),
        "colour": colour_bytes,
        "colour_format": fmt,
        "depth": depth_bytes,
        "depth_nonfinite_px": nonfinite,
        "labels": labels,
        "pepper_boxes": None,
        "world_frame": pose.world_frame if pose else None,
        "world_from_camera_rotation": pose.rotation.reshape(-1).tolist() if pose else None,
        "world_from_camera_translation": pose.translation.tolist() if pose else None,
        "_out_of_range": out_of_range,  # for the summary; not a column
    }
    return row, problems


def _error_rows(
    problems: list[_Problem], file: str, stem: str, sha: str, facts: dict | None
) -> list[dict]:
    facts = facts or {}
    return [
        {
            "file": file,
            "recording": stem,
            "recording_sha256": sha,
            "cultivar": facts.get("cultivar"),
            "trip": facts.get("trip"),
            "level": p.level,
            "topic": p.topic,
            "stamp_ns": p.stamp_ns,
            "log_time_ns": p.log_time_ns,
            "reason": p.reason,
        }
        for p in problems
    ]


def _strict_failure(path: str, problems: list[_Problem]) -> RecordingError:
    head = "; ".join(
        p.reason + (f" (stamp {p.stamp_ns})" if p.stamp_ns is not None else "")
        for p in problems[:5]
    )
    more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
    return RecordingError(
        f"{path}: --strict: {len(problems)} problem(s), nothing written: {head}{more}"
    )


def ingest_recording(
    path: str | Path,
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> IngestSummary:
    """Ingest one recording into the frames dataset (replacing its rows); returns its summary.

    Raises RecordingError when the recording as a whole cannot be ingested (after recording
    that in ingest_errors, unless strict) and OSError for I/O trouble (worth a retry).
    """
    t0 = time.perf_counter()
    path = str(path)
    stem = Path(path).stem
    summary = IngestSummary(file=path, recording=stem)
    scan = Scan(path)
    facts = None
    try:
        summary.sha256 = sha = file_sha256(path)
        summary.bytes = os.path.getsize(path)
        plan = _plan(path, opts, scan, _annotation_index(opts, stem))
    except RecordingError as exc:
        if not opts.strict and summary.sha256:
            storage.replace(
                ERRORS,
                summary.sha256,
                _error_rows([_Problem("recording", str(exc))], path, stem, summary.sha256, facts),
            )
        raise
    facts = plan.facts
    problems = plan.problems
    if opts.strict and problems:
        raise _strict_failure(path, problems)
    summary.cultivar, summary.site, summary.trip = facts["cultivar"], facts["site"], facts["trip"]
    summary.topics = {
        "colour": plan.streams.colour,
        "depth": plan.streams.depth,
        "calibration": plan.streams.calibration,
    }
    summary.colour_messages, summary.depth_messages, summary.calibration_messages = plan.counts
    summary.paired = len(plan.pairing.pairs)
    summary.unpaired_colour = len(plan.pairing.unpaired_colour)
    summary.unpaired_depth = len(plan.pairing.unpaired_depth)
    summary.messages_lost = scan.messages_lost
    summary.damage = scan.damage.describe() if scan.damage else None
    summary.annotations_unmatched = len(
        set(_annotation_index(opts, stem)) - {j.stamp_ns for j in plan.jobs}
    )
    summary.calibration_after = sum(not j.calibration_precedes for j in plan.jobs)
    if not plan.jobs:
        c, d = plan.counts[0], plan.counts[1]
        reason = (
            f"{path}: no frames: {c} colour and {d} depth message(s) on "
            f"{plan.streams.colour} / {plan.streams.depth}, none paired within "
            f"{opts.ingest.pair_tolerance_ns / 1e6:g} ms"
        )
        if not opts.strict:
            storage.replace(
                ERRORS,
                sha,
                _error_rows([*problems, _Problem("recording", reason)], path, stem, sha, facts),
            )
        raise RecordingError(reason)

    constant = {
        "site": facts["site"],
        "date": facts["date"],
        "robot": facts["robot"],
        "source": "mcap",
        "recording": stem,
        "recording_sha256": sha,
    }
    total = len(plan.jobs)
    done = 0
    with (
        storage.writer(FRAMES, sha, cultivar=facts["cultivar"], trip=facts["trip"]) as part,
        ThreadPoolExecutor(max_workers=opts.threads, thread_name_prefix="ingest") as pool,
    ):
        inflight: deque[Future] = deque()
        batch: list[dict] = []

        def drain(limit: int) -> None:
            nonlocal done
            while len(inflight) > limit:
                row, found = inflight.popleft().result()
                problems.extend(found)
                done += 1
                if row is None:
                    summary.skipped += 1
                else:
                    row.update(constant)
                    summary.nonfinite_depth_px += row["depth_nonfinite_px"] or 0
                    summary.out_of_range_depth_px += row.pop("_out_of_range", 0)
                    summary.labelled += row["labels"] is not None
                    batch.append(row)
                if opts.strict and found:
                    raise _strict_failure(path, found)
                if len(batch) >= _BATCH_ROWS:
                    part.write_rows(batch)
                    batch.clear()
                if progress:
                    progress(done, total)

        pending: dict[int, _Job] = {}
        decoders = Decoders()
        scan2 = Scan(path)
        wanted = {plan.streams.colour, plan.streams.depth}
        ordinals: Counter = Counter()
        changed: set[int] = set()  # jobs whose messages no longer decode
        # CRCs checked again: walk 2 must skip exactly the damage walk 1 skipped
        for channel, schema, message in walk(path, scan2, topics=wanted):
            ordinal = ordinals[channel.topic]
            ordinals[channel.topic] += 1
            hit = plan.by_ordinal.get((channel.topic, ordinal))
            if hit is None:
                continue
            index, which, log_time, stamp = hit
            job = plan.jobs[index]
            try:  # it decoded in walk 1: failing now means the file changed under us
                if message.log_time != log_time:
                    raise D.FrameError(f"log time {message.log_time}, walk 1 read {log_time}")
                msg = decoders.decoder(channel, schema)(message.data)
                img = D.image_msg(msg, compressed=channel.schema_name in D.COMPRESSED_SCHEMAS)
                if img.stamp_ns != stamp:
                    raise D.FrameError(f"stamp {img.stamp_ns}, walk 1 read {stamp}")
            except Exception as exc:  # noqa: BLE001 - recorded; the frame is skipped
                if index not in changed:
                    changed.add(index)
                    problems.append(
                        _Problem(
                            "frame",
                            f"{channel.topic}: message changed on the second read: {exc}",
                            channel.topic,
                            job.stamp_ns,
                            message.log_time,
                        )
                    )
                continue
            if index in changed:
                continue
            setattr(job, which, img)
            pending[index] = job
            if job.colour is not None and job.depth is not None:
                del pending[index]
                inflight.append(
                    pool.submit(_encode, job, opts.png_compression, opts.ingest.max_image_pixels)
                )
                drain(2 * opts.threads + 2)
        drain(0)
        for index in changed:
            pending.pop(index, None)
            summary.skipped += 1
        for job in pending.values():  # a message that walk 1 read and walk 2 did not
            summary.skipped += 1
            problems.append(
                _Problem(
                    "frame", "message vanished on the second read", job.colour_topic, job.stamp_ns
                )
            )
        if opts.strict and problems:
            raise _strict_failure(path, problems)
        if batch:
            part.write_rows(batch)
        summary.frames = part.rows
    summary.errors = len(problems)
    if not summary.frames:  # every paired frame was broken
        reason = f"{path}: no frame could be ingested ({summary.skipped} broken)"
        storage.replace(
            ERRORS,
            sha,
            _error_rows([*problems, _Problem("recording", reason)], path, stem, sha, facts),
        )
        raise RecordingError(reason)
    storage.replace(ERRORS, sha, _error_rows(problems, path, stem, sha, facts))
    summary.errors = len(problems)
    summary.seconds = time.perf_counter() - t0
    return summary


def ingest_safely(
    path: str | Path,
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> IngestSummary:
    """ingest_recording, with a failed recording returned as a summary instead of raised."""
    t0 = time.perf_counter()
    try:
        return ingest_recording(path, storage, opts, progress)
    except RecordingError as exc:
        return IngestSummary(
            file=str(path),
            recording=Path(path).stem,
            status="failed",
            error=str(exc),
            errors=1,
            seconds=time.perf_counter() - t0,
        )


def ingest_paths(
    paths: Iterable[str | Path],
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    on_start: Callable[[Path], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_done: Callable[[IngestSummary], None] | None = None,
) -> list[IngestSummary]:
    """Every recording of `paths` (files or directories); one failure never stops the rest."""
    out = []
    for p in expand_paths(paths):
        if on_start:
            on_start(p)
        try:
            s = ingest_safely(p, storage, opts, progress)
        except OSError as exc:
            s = IngestSummary(
                file=str(p),
                recording=p.stem,
                status="failed",
                error=f"{p}: I/O error: {exc}",
                errors=1,
            )
        out.append(s)
        if on_done:
            on_done(s)
    return out


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class ImagesSummary:
    directory: str
    labels: str
    cultivar: str
    trip: str
    status: str = "ok"
    error: str | None = None
    images: int = 0  # rows written
    labelled: int = 0  # with a mask
    with_peduncle: int = 0
    pepper_boxes: int = 0
    peduncle_regions: int = 0
    unlabelled: int = 0  # images the labels file does not mention (or gives no usable region)
    ignored_regions: dict[str, int] = field(default_factory=dict)
    missing_images: list[str] = field(default_factory=list)  # in the labels, not in DIR
    errors: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _image_format(data: bytes) -> str | None:
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


def ingest_images(
    directory: str | Path,
    labels_file: str | Path,
    storage: Storage,
    *,
    cultivar: str,
    trip: str,
    site: str | None = None,
    date: str | None = None,
    mapping: LabelMapping | None = None,
    annotation: AnnotationConfig = AnnotationConfig(),
    strict: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ImagesSummary:
    """Colour images with polygon labels into the frames dataset (depth and intrinsics null).

    One row (and one part, keyed by the image's sha256) per image of `directory`; re-importing
    replaces the rows. Problems (unreadable images, bad regions, images the labels name but the
    directory lacks) go to ingest_errors; with `strict` any problem raises before anything is
    written.
    """
    from .annotations import LabelError, rasterise, read_labels

    t0 = time.perf_counter()
    mapping = mapping or LabelMapping()
    directory, labels_file = Path(directory), Path(labels_file)
    for name, value in (("cultivar", cultivar), ("trip", trip)):
        check_partition_value(name, value)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such directory")
    summary = ImagesSummary(str(directory), str(labels_file), cultivar, trip)
    labels = read_labels(labels_file, mapping)  # LabelError: the whole file is unusable
    files = sorted(
        p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    by_name = {p.name: p for p in files}
    summary.missing_images = sorted(n for n in labels if Path(n).name not in by_name)
    labels_sha = file_sha256(labels_file)
    general = [
        _Problem("labels", f"{labels_file}: labels name {n}, which is not in {directory}")
        for n in summary.missing_images
    ]
    ignored: Counter = Counter()

    def build(path: Path) -> tuple[dict | None, str, list[_Problem]]:
        data = path.read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            return None, sha, [_Problem("frame", f"{path}: not a readable image")]
        height, width = image.shape[:2]
        fmt = _image_format(data)
        colour = data if fmt else encode_png(image)
        item = labels.get(path.name)
        problems: list[_Problem] = []
        mask_bytes, boxes = None, None
        if item is not None:
            try:
                if item.width and item.height and (item.width, item.height) != (width, height):
                    raise LabelError(
                        f"{labels_file}: {path.name} is labelled as "
                        f"{item.width}x{item.height}, the image is {width}x{height}"
                    )
                r = rasterise(item, width, height, mapping, annotation.peduncle_margin_px)
                ignored.update(r.ignored)
                boxes = [b._asdict() for b in r.pepper_boxes]
                if r.mask is not None:
                    mask_bytes = encode_png(r.mask)
                    summary.labelled += 1
                    summary.with_peduncle += r.peduncles > 0
                    summary.peduncle_regions += r.peduncles
                    summary.pepper_boxes += len(r.pepper_boxes)
            except LabelError as exc:
                problems.append(_Problem("labels", str(exc)))
                boxes = None
        if mask_bytes is None:
            summary.unlabelled += 1
        row = {
            "site": site,
            "date": date,
            "robot": None,
            "source": "images",
            "recording": path.stem,
            "recording_sha256": sha,
            "stamp_ns": 0,
            "depth_stamp_ns": None,
            "frame_id": None,
            "width": width,
            "height": height,
            "fx": None,
            "fy": None,
            "cx": None,
            "cy": None,
            "distortion_model": None,
            "distortion": None,
            "colour": colour,
            "colour_format": fmt or "png",
            "depth": None,
            "depth_nonfinite_px": None,
            "labels": mask_bytes,
            "pepper_boxes": boxes,
            "world_frame": None,
            "world_from_camera_rotation": None,
            "world_from_camera_translation": None,
        }
        return row, sha, problems

    if strict:  # a dry run first: nothing is written unless every image and region is fine
        found = list(general)
        for path in files:
            _, _, problems = build(path)
            found += problems
        if found:
            raise RecordingError(_strict_failure(str(labels_file), found).args[0])
        summary.labelled = summary.with_peduncle = summary.peduncle_regions = 0
        summary.pepper_boxes = summary.unlabelled = 0
        ignored.clear()
    for n, path in enumerate(files, start=1):
        row, sha, problems = build(path)
        if row is not None:
            storage.replace(FRAMES, sha, [row], cultivar=cultivar, trip=trip)
            summary.images += 1
        storage.replace(
            ERRORS,
            sha,
            _error_rows(problems, str(path), path.stem, sha, {"cultivar": cultivar, "trip": trip}),
        )
        summary.errors += len(problems)
        if progress:
            progress(n, len(files))
    storage.replace(
        ERRORS,
        labels_sha,
        _error_rows(
            general,
            str(labels_file),
            labels_file.stem,
            labels_sha,
            {"cultivar": cultivar, "trip": trip},
        ),
    )
    summary.errors += len(general)
    summary.ignored_regions = dict(sorted(ignored.items()))
    summary.seconds = time.perf_counter() - t0
    return summary


def with_overrides(opts: IngestOptions, **kw: Any) -> IngestOptions:
    return replace(opts, **{k: v for k, v in kw.items() if v is not None})


__all__ = [
    "AnnotationConfig",
    "ImagesSummary",
    "LabelMapping",
    "ingest_images",
    "IngestOptions",
    "IngestSummary",
    "RecordingError",
    "expand_paths",
    "file_sha256",
    "ingest_paths",
    "ingest_recording",
    "ingest_safely",
    "trip_facts",
]
