"""Walk 1 of a recording's ingest: the plan, decided from headers alone.

``plan_recording`` decodes every camera-related message's header (stamps, encodings, sizes),
the calibrations, the transforms and the ``field_trip`` metadata, without keeping any pixels; it
then picks the colour / depth / calibration streams, decides the trip facts, pairs colour and
depth by stamp, and decides each frame's calibration, pose and annotation: one ``Job`` per frame
to encode in walk 2, everything that can be checked without pixels checked, the rest recorded as
problems.
"""

from __future__ import annotations

import os
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import IngestConfig
from ..names import check_date, check_directory, check_slug, nfc
from ..recording import decode as D
from ..recording.pairing import CalibrationLookup, Pairing, TransformTree, pair_by_stamp
from ..recording.reader import Decoders, RecordingError, Scan, walk
from ..recording.streams import Streams, TopicInfo, select_streams
from .problems import Problem

TRIP_METADATA = "field_trip"  # the MCAP metadata record of the trip facts
TRIP_FACTS = ("cultivar", "site", "trip", "date", "robot")


def trip_facts(
    path: str,
    metadata: dict[str, dict[str, str]],
    overrides: Mapping[str, str | None],
    cultivars: Sequence[str],
    if_missing: Mapping[str, str] | None = None,
    conflicts: Mapping[str, Mapping[str, Sequence[str]]] | None = None,
) -> dict:
    """cultivar, site, trip, date, robot: `overrides` (the command line) first, then the
    field_trip record, then `if_missing` (facts for recordings that name none). Cultivar, site and trip must be slugs (`peduncle.names`), the date
    YYYY-MM-DD (`check_date`); the cultivar one of `cultivars` unless that is empty (an optional
    allow-list). `conflicts` (``Scan.metadata_conflicts``): a fact that the file's field_trip
    records give different values is an error naming them, unless `overrides` has it."""
    meta = metadata.get(TRIP_METADATA, {})
    clash = {
        k: v for k, v in ((conflicts or {}).get(TRIP_METADATA) or {}).items() if k in TRIP_FACTS
    }
    for name, values in sorted(clash.items()):
        if not overrides.get(name):  # the command line's value resolves it
            raise RecordingError(
                f"{path}: the recording's {TRIP_METADATA!r} metadata records disagree on "
                f"{name}: {' vs '.join(repr(v) for v in values)}; give --{name}"
            )

    def pick(name: str) -> str | None:
        value = overrides.get(name) or meta.get(name) or (if_missing or {}).get(name)
        return str(value).strip() or None if value is not None else None

    facts = {k: pick(k) for k in TRIP_FACTS}
    facts["trip"] = facts["trip"] or facts["date"]
    have = f"metadata records: {sorted(metadata) or 'none'}"
    for name in ("cultivar", "trip"):
        if not facts[name]:
            raise RecordingError(
                f"{path}: no {name}: the recording's {TRIP_METADATA!r} metadata has none "
                f"({have}); give --{name}" + (" (or --date)" if name == "trip" else "")
            )
    for name in ("cultivar", "site", "trip"):
        if facts[name] is None:
            continue
        try:
            check_slug(name, facts[name])
        except ValueError as exc:
            where = (
                "given"
                if overrides.get(name) or not meta.get(name)
                else f"in the {TRIP_METADATA!r} metadata"
            )
            raise RecordingError(f"{path}: {exc} ({where}; give --{name})") from exc
    if facts["date"] is not None:  # stored in every frame's date column as it is
        where = "given" if overrides.get("date") else f"the {TRIP_METADATA!r} metadata's"
        try:
            check_date("date", facts["date"])
        except ValueError as exc:
            raise RecordingError(f"{path}: {where} {exc}; give --date") from exc
    if cultivars and facts["cultivar"] not in cultivars:
        raise RecordingError(
            f"{path}: unknown cultivar {facts['cultivar']!r} (known: {', '.join(cultivars)}); "
            "give --cultivar, or add it to ingest.cultivars "
            f"(--set 'ingest.cultivars=[{', '.join(repr(c) for c in cultivars)}, ...]')"
        )
    return facts


@dataclass
class Job:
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


@dataclass
class Plan:
    """What walk 2 reads and encodes, and what walk 1 already found wrong."""

    streams: Streams
    facts: dict
    jobs: list[Job]
    problems: list[Problem]
    # (topic, ordinal) -> (job, colour|depth, log time, stamp): walk 2 checks it met the
    # message walk 1 planned with
    by_ordinal: dict[tuple[str, int], tuple[int, str, int, int]]
    pairing: Pairing
    counts: tuple[int, int, int]  # colour, depth, calibration messages


def _scan_headers(path: str, scan: Scan, problems: list[Problem], max_pixels: int):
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
            info.first_error = info.first_error or reason  # once "see ingest_errors": none there
            stamp = None
            if info.role in ("image", "compressed"):
                images.setdefault(channel.topic, []).append((ordinal, None, message.log_time))
                stamp = _try_stamp(msg) if msg is not None else None
            problems.append(
                Problem(
                    "frame", f"{channel.topic}: {reason}", channel.topic, stamp, message.log_time
                )
            )
    return topics, images, calibrations, transforms


def _try_stamp(msg: Any) -> int | None:
    try:
        return D._header_stamp(msg)[0]
    except Exception:  # noqa: BLE001
        return None


def plan_recording(
    path: str,
    scan: Scan,
    config: IngestConfig,
    overrides: Mapping[str, str | None],
    annotations: dict[int, str],
    if_missing: Mapping[str, str] | None = None,
) -> Plan:
    """Walk 1 over the recording at `path` (its damage recorded in `scan`): the plan of walk 2.

    `overrides`: the trip facts given on the command line; `annotations`: stamp -> mask path;
    `if_missing`: trip facts for a recording whose metadata names none.
    Raises RecordingError when the recording as a whole cannot be ingested; its ``facts``
    attribute holds the trip facts where the metadata or `overrides` tell them (else None), so
    that the failure's ingest_errors rows say which cultivar and trip it was for.
    """
    try:
        return _plan(path, scan, config, overrides, annotations, if_missing)
    except RecordingError as exc:
        if getattr(exc, "facts", None) is None:
            try:
                exc.facts = trip_facts(
                    path,
                    scan.metadata,
                    overrides,
                    config.cultivars,
                    if_missing,
                    scan.metadata_conflicts,
                )
            except RecordingError:
                exc.facts = None
        raise


def _plan(
    path: str,
    scan: Scan,
    config: IngestConfig,
    overrides: Mapping[str, str | None],
    annotations: dict[int, str],
    if_missing: Mapping[str, str] | None = None,
) -> Plan:
    problems: list[Problem] = []
    topics, images, calibrations, transforms = _scan_headers(
        path, scan, problems, config.max_image_pixels
    )
    if scan.damage is not None:
        lost = scan.messages_lost
        problems.append(
            Problem(
                "damage",
                scan.damage.describe()
                + (
                    f"; {lost} message(s) lost"
                    if lost is not None
                    else "; the count of lost messages is unknown"
                    # an MCAP file's reason; a bag's (a storage file metadata.yaml omits) is said
                    + ("" if scan.damage.where else " (no intact summary)")
                ),
            )
        )
    if scan.messages_read == 0:
        extra = f" ({scan.damage.describe()})" if scan.damage else ""
        raise RecordingError(f"{path}: empty recording: no messages{extra}")
    streams = select_streams(path, topics, config)
    facts = trip_facts(
        path, scan.metadata, overrides, config.cultivars, if_missing, scan.metadata_conflicts
    )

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
        config.pair_tolerance_ns,
    )
    jobs: list[Job] = []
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
            problems.append(Problem("frame", reason, streams.colour, cm.stamp_ns))
            continue
        try:
            pose = tree.pose(cm.frame_id, cm.stamp_ns) if tree and cm.frame_id else None
        except D.FrameError as exc:
            problems.append(Problem("frame", f"camera transform: {exc}", None, cm.stamp_ns))
            pose = None
        job = Job(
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
    return Plan(streams, facts, jobs, problems, by_ordinal, pairing, counts)


def _usable(items, topic: str, kind: str, problems: list[Problem]):
    """Messages of a chosen stream that decoded and carry an encoding of its kind."""
    table = D.COLOUR_ENCODINGS if kind == "colour" else D.DEPTH_ENCODINGS
    out = []
    for o, m, lt in items:
        if m is None:
            continue  # already a problem: it did not decode
        if (m.compressed and kind == "depth") or (not m.compressed and m.encoding not in table):
            what = f"{m.encoding!r}" + (" (compressed)" if m.compressed else "")
            problems.append(
                Problem(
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


def _dedupe(items, topic: str, problems: list[Problem]):
    seen: set[int] = set()
    out = []
    for item in items:
        stamp = item[1].stamp_ns
        if stamp in seen:
            problems.append(
                Problem(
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


@dataclass(frozen=True)
class RecordingAnnotations:
    """One recording's annotation folder, ``<annotations>/<stem>/``."""

    folder: str | None  # None: no folder for this recording (its stored labels stay as they are)
    masks: dict[int, str]  # stamp_ns -> the mask's path
    odd: tuple[str, ...] = ()  # PNG files whose name is no stamp (``<stamp_ns>.png``)


_STAMP_NAME = re.compile(r"[0-9]+")


def check_annotations(
    annotations: str | os.PathLike[str] | None, what: str = "annotations"
) -> None:
    """A given annotations folder must be a directory: FileNotFoundError / NotADirectoryError
    naming it (`what`: how the caller calls it, e.g. ``--annotations``), before anything is
    written. A missing folder would otherwise leave every frame unlabelled, silently."""
    if annotations is not None:
        check_directory(annotations, what)


def annotation_folder(annotations: str | os.PathLike[str] | None, stem: str) -> Path | None:
    """The annotation folder of recording `stem`: ``<annotations>/<stem>``, else the one folder
    whose name is the stem in Unicode NFC (`nfc`); None when there is none."""
    if not annotations:
        return None
    root = Path(annotations)
    exact = root / stem
    if exact.is_dir():
        return exact
    want = nfc(stem)
    try:
        entries = sorted(root.iterdir())
    except OSError:
        return None
    for entry in entries:
        if nfc(entry.name) == want and entry.is_dir():
            return entry
    return None


def recording_annotations(
    annotations: str | os.PathLike[str] | None, stem: str
) -> RecordingAnnotations:
    """The annotators' masks of recording `stem`, ``<annotations>/<stem>/<stamp_ns>.png``
    (`annotation_folder`; ``.PNG`` too). Not opened here: `encode` refuses what is not a
    regular file. Hidden files (``._*`` from macOS) are passed over."""
    directory = annotation_folder(annotations, stem)
    if directory is None:
        return RecordingAnnotations(None, {})
    masks: dict[int, str] = {}
    odd = []
    for p in sorted(directory.iterdir()):
        if p.suffix.lower() != ".png" or p.name.startswith("."):
            continue
        if _STAMP_NAME.fullmatch(p.stem):
            masks[int(p.stem)] = str(p)
        else:
            odd.append(str(p))
    return RecordingAnnotations(str(directory), masks, tuple(odd))


def annotation_index(annotations: str | None, stem: str) -> dict[int, str]:
    """The annotators' masks of recording `stem`: stamp_ns -> its mask's path
    (`recording_annotations`)."""
    return recording_annotations(annotations, stem).masks
