"""Ingest of field recordings (MCAP, rosbag2, ROS 1 bags) into the frames dataset.

``ingest_recording`` reads one recording in two walks over the file:

1. *plan* (``plan.py``): decode every camera-related message's header (stamps, encodings,
   sizes), the calibrations, the transforms and the ``field_trip`` metadata; pick the colour /
   depth / calibration streams; pair colour and depth by stamp; decide each frame's calibration,
   pose and annotation; check everything that can be checked without pixels;
2. *encode*: walk again, decode only the messages that are part of a pair, and encode each
   frame (PNG colour, 16-bit PNG depth; ``encode.py``) on a small thread pool (OpenCV releases
   the GIL) while the reader goes on; rows stream into a temporary Parquet file that replaces
   the recording's part in one rename.

Re-ingesting a recording (``StoredFrames``): without an annotation folder for it, the labels
its stored frames have are kept; a file with other bytes under the name of a stored recording
of the same cultivar and trip replaces that part (removed once the new part is in place; a
damaged copy lacking some of its frames does not). Two ingests of one file at once take turns on
its lock (``recording_lock``) from that read to the commit, so the second keeps the first's labels.

Memory is bounded by the messages waiting for their partner, not by the recording's length
(and, on a re-ingest that keeps labels, by the stored masks, a few KB a frame).
Problems with single frames are returned as rows of the ``ingest_errors`` dataset; problems with
the recording as a whole raise ``RecordingError``; with ``strict`` any problem raises and nothing
is written.
"""

from __future__ import annotations

import bisect
import hashlib
import os
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePath
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from ..codecs import PNG_COMPRESSION
from ..config import IngestConfig
from ..datasets import FRAMES, INGEST_ERRORS
from ..evaluation import move_truth
from ..names import shown_path, unicode_form
from ..recording import decode as D
from ..recording.bags import ROSBAG2_METADATA, recording_format, recording_sha256, recording_size
from ..recording.reader import Decoders, RecordingError, Scan, walk
from ..storage import DATASETS, DatasetError, Storage, partition_filter
from .encode import encode_frame
from .plan import (
    TRIP_FACTS,
    Job,
    annotation_folder,
    check_annotations,
    nfc,
    plan_recording,
    recording_annotations,
)
from .problems import Problem, error_rows, strict_failure

_BATCH_ROWS = 16
SHOWN_FILES = 5  # file paths (and label problems) a summary names; its counts count them all


@dataclass(frozen=True)
class IngestOptions:
    ingest: IngestConfig = field(default_factory=IngestConfig)
    annotations: str | None = None  # directory: <stem>/<stamp_ns>.png
    cultivar: str | None = None  # overrides of the recording's field_trip metadata
    site: str | None = None
    trip: str | None = None
    date: str | None = None
    robot: str | None = None
    # trip facts for a recording whose metadata names none (a ROS 1 bag carries no metadata):
    # `run field-trip --cultivar`, which must not relabel the recordings that name their own
    facts_if_missing: dict[str, str] = field(default_factory=dict)
    strict: bool = False
    workers: int = 0  # encoder threads; 0: one per core
    png_compression: int = PNG_COMPRESSION

    def __post_init__(self) -> None:
        # a negative count reached the thread pool ("max_workers must be greater than 0")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(
                f"workers must be a whole number >= 0 (0: one per core), not {self.workers!r}"
            )

    @property
    def threads(self) -> int:
        if self.workers:
            return self.workers
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not on Linux
            return max(1, os.cpu_count() or 1)

    @property
    def trip_overrides(self) -> dict[str, str | None]:
        """The trip facts given here (the command line); None: the recording's metadata's."""
        return {name: getattr(self, name) for name in TRIP_FACTS}


@dataclass
class IngestSummary:
    file: str
    recording: str
    sha256: str | None = None
    status: str = "ok"  # ok | failed | duplicate (the same bytes as an earlier file: not written)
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
    labelled: int = 0  # frames written with labels (labels_kept included)
    labels_kept: int = 0  # of them: stored labels kept (no annotation folder, or a bad mask)
    label_problems: int = 0  # masks that could not be used (ingest_errors rows, level labels)
    label_problem_reasons: list[str] = field(default_factory=list)  # the first SHOWN_FILES
    annotations_unmatched: int = 0  # masks of the recording's folder that match no frame
    annotations_unmatched_files: list[str] = field(default_factory=list)  # the first SHOWN_FILES
    # masks of frames skipped as damaged (their frame's problem is in ingest_errors): not used
    annotations_skipped: int = 0
    annotations_skipped_files: list[str] = field(default_factory=list)  # the first SHOWN_FILES
    replaced: list[str] = field(default_factory=list)  # sha256 of the earlier bytes replaced
    # labelled frames of the replaced bytes that are gone or differ, no annotation folder given
    labels_dropped: int = 0
    # labelled frames of these bytes that the annotation folder has no mask for: unlabelled now,
    # as the folder says (once without a word, "0 labels dropped")
    labels_removed: int = 0
    notes: list[str] = field(default_factory=list)  # topics passed over; what a re-ingest did
    nonfinite_depth_px: int = 0
    out_of_range_depth_px: int = 0  # negative, >= 65.535 m or 16UC1 65535 (saturated): set to 0
    calibration_after: int = 0  # frames whose only calibrations come after them
    messages_lost: int | None = 0  # None: lost to damage, count unknown
    damage: str | None = None
    bytes: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def failed(self) -> bool:
        return self.status == "failed"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


RECORDING_SUFFIXES = (".mcap", ".bag")  # lower case: names are matched in any case
UNCLOSED_SUFFIX = ".bag.active"


NOT_UTF8 = "the file name is not valid UTF-8 (its bytes are shown as \\x escapes): rename the file"


def record_unnamed(storage: Storage, shown: str, sha: str) -> IngestSummary:
    """A recording refused for its file name (`shown`: `shown_path` of it) in ingest_errors,
    where the path itself cannot go (a flow's parameters, JSON): its failed summary."""
    error = f"{shown}: {NOT_UTF8}"
    stem = recording_stem(shown)
    storage.replace(
        INGEST_ERRORS, sha, error_rows([Problem("recording", error)], shown, stem, sha, None)
    )
    return IngestSummary(
        file=shown, recording=stem, sha256=sha, status="failed", error=error, errors=1
    )


def recording_stem(path: str | Path) -> str:
    """A recording's name: a file's stem, a rosbag2 directory's whole name (dots and all)."""
    p = Path(path)
    return p.name if p.is_dir() else p.stem


def is_recording_name(name: str) -> bool:
    """A file name of a recording: .mcap or .bag in any case (a camera's DUCATI_RUN.MCAP), or
    .bag.active (a ROS 1 recorder still writing, or killed: listed so that ingest says so)."""
    return PurePath(name).suffix.lower() in RECORDING_SUFFIXES or name.lower().endswith(
        UNCLOSED_SUFFIX
    )


def find_recordings(directory: Path) -> list[Path]:
    """The recordings under `directory` (sorted): .mcap and .bag files (any case, and .bag.active)
    and rosbag2 directories (with metadata.yaml) as one recording each, not their storage files.

    Not only what can be read is listed, so that ingest reports it as failed instead of passing
    over it: a FIFO, a dangling link, a folder named like a recording, a folder of .db3 files
    without metadata.yaml (a killed recorder's), a folder that cannot be listed. Links to folders
    are followed (a trip's recordings spread over disks), each real folder walked once (a link to
    a parent does not loop)."""
    found: list[Path] = []
    walked: set[str] = set()  # real paths of the folders walked

    def unlistable(exc: OSError) -> None:
        found.append(Path(exc.filename))  # its ingest fails with the I/O error

    for root, dirs, files in os.walk(directory, onerror=unlistable, followlinks=True):
        real = os.path.realpath(root)
        if real in walked:  # a cycle, or a second way to a folder already listed
            dirs.clear()
            continue
        walked.add(real)
        here = Path(root)
        if (here / ROSBAG2_METADATA).is_file():
            found.append(here)
            dirs.clear()  # its storage files are not recordings of their own
            continue
        if (here != directory and is_recording_name(here.name)) or any(
            PurePath(f).suffix.lower() == ".db3" for f in files
        ):
            found.append(here)  # not a recording: `recording_format` says why
        dirs.sort()
        found += [here / f for f in files if is_recording_name(f)]
    return sorted(found)


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given, directories as the recordings under them (``find_recordings``)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = find_recordings(p)
            if not found:
                raise FileNotFoundError(
                    f"{p}: no recordings in this directory (.mcap or .bag files, or rosbag2 "
                    f"directories with {ROSBAG2_METADATA})"
                )
            out += found
        elif p.exists() or p.is_symlink():  # ingest reports what cannot be read
            out.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or directory")
    seen: set[Path] = set()
    return [p for p in out if not (p.resolve() in seen or seen.add(p.resolve()))]


def ingest_recording(
    path: str | Path,
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    progress: Callable[[int, int], None] | None = None,
    sha256: str | None = None,
    this_run: Mapping[str, str] | None = None,
) -> IngestSummary:
    """Ingest one recording into the frames dataset (replacing its rows); returns its summary.
    `this_run`: {sha256: file} of the recordings an `ingest_paths` run has written so far (one
    of them under this recording's name in its trip is another file, not earlier bytes).

    Raises RecordingError when the recording as a whole cannot be ingested (after recording
    that in ingest_errors, unless strict) and OSError for I/O trouble (worth a retry); a given
    annotations folder that is not a directory raises before anything is read or written.
    `sha256`: its content hash when the caller has it already (`hashes_and_repeats`).

    Re-ingesting (`StoredFrames`): without an annotation folder for the recording, the labels its
    stored frames already have are kept; a file with other bytes under the name of a stored
    recording of the same cultivar and trip replaces that part once its own part is written.
    """
    t0 = time.perf_counter()
    check_annotations(opts.annotations)
    path = str(path)
    shown = shown_path(path)  # what summaries and ingest_errors say (a name may not be UTF-8)
    stem = recording_stem(shown)
    summary = IngestSummary(file=shown, recording=stem)
    scan = Scan(path)
    annotations = recording_annotations(opts.annotations, stem)
    try:
        summary.sha256 = sha = sha256 or recording_sha256(path)
        summary.bytes = recording_size(path)
        if shown != path:  # the name would be the recording's, in every dataset and report
            raise RecordingError(f"{shown}: {NOT_UTF8}")
        fmt = recording_format(path)
        plan = plan_recording(
            path, scan, opts.ingest, opts.trip_overrides, annotations.masks, opts.facts_if_missing
        )
    except RecordingError as exc:
        if not opts.strict and summary.sha256:
            storage.replace(
                INGEST_ERRORS,
                summary.sha256,
                error_rows(
                    [Problem("recording", str(exc))],
                    shown,
                    stem,
                    summary.sha256,
                    getattr(exc, "facts", None),  # where known: a later good ingest drops it
                ),
            )
        raise
    facts = plan.facts
    problems = plan.problems
    if opts.strict and problems:
        raise strict_failure(path, problems)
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
    planned = {j.stamp_ns for j in plan.jobs}
    unmatched = sorted(
        [p for stamp, p in annotations.masks.items() if stamp not in planned] + [*annotations.odd]
    )
    summary.annotations_unmatched = len(unmatched)
    summary.annotations_unmatched_files = unmatched[:SHOWN_FILES]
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
                INGEST_ERRORS,
                sha,
                error_rows([*problems, Problem("recording", reason)], path, stem, sha, facts),
            )
        raise RecordingError(reason)
    relabel = annotations.folder is not None  # else the stored labels stay
    # Held from reading what is stored of these bytes to the commit of their part: a concurrent
    # ingest of them (one with annotations) must not commit in between, as its labels would be
    # replaced by this part's, read before (sweep 11: 0 labelled frames, both runs exit 0).
    with recording_lock(storage, sha, facts, stem):
        # read even when relabelling: a mask that does not read keeps the frame's stored label
        stored = stored_frames(storage, sha, stem, facts)
        clash = sorted(k for k in stored.earlier if this_run and k in this_run)
        if clash or stored.image_named:  # two files of one run under one name (two robots'
            # run_000): never replace; an image of the name: they would share one split
            how = (
                f"was ingested from {this_run[clash[0]]} in this run, with other bytes"
                if clash
                else "is the name of an image stored there by ingest-images"
            )
            reason = (
                f"{path}: recording {stem} of {facts['cultivar']}/{facts['trip']} {how}: not "
                "ingested (a recording is known by its name in its trip: rename one, or give it "
                "another --trip)"
            )
            if not opts.strict:
                storage.replace(
                    INGEST_ERRORS,
                    sha,
                    error_rows([Problem("recording", reason)], path, stem, sha, facts),
                )
            raise RecordingError(reason)
        if not opts.strict:  # a stored part that does not read is no problem of this file
            problems.extend(stored.problems)

        constant = {
            "site": facts["site"],
            "date": facts["date"],
            "robot": facts["robot"],
            "source": fmt,  # mcap | rosbag2 | rosbag1
            "recording": stem,
            "recording_sha256": sha,
        }
        total = len(plan.jobs)
        done = 0
        written: set[int] = set()  # stamps
        labelled: set[int] = set()
        try:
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
                            bad_mask = relabel and any(p.level == "labels" for p in found)
                            if row["labels"] is None and (bad_mask or not relabel):
                                row["labels"] = stored.labels_for(row)
                                summary.labels_kept += row["labels"] is not None
                            summary.nonfinite_depth_px += row["depth_nonfinite_px"] or 0
                            summary.out_of_range_depth_px += row.pop("_out_of_range", 0)
                            summary.labelled += row["labels"] is not None
                            written.add(row["stamp_ns"])
                            if row["labels"] is not None:
                                labelled.add(row["stamp_ns"])
                            batch.append(row)
                        if opts.strict and found:
                            raise strict_failure(path, found)
                        if len(batch) >= _BATCH_ROWS:
                            part.write_rows(batch)
                            batch.clear()
                        if progress:
                            progress(done, total)

                pending: dict[int, Job] = {}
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
                            raise D.FrameError(
                                f"log time {message.log_time}, walk 1 read {log_time}"
                            )
                        msg = decoders.decoder(channel, schema)(message.data)
                        img = D.image_msg(
                            msg, compressed=channel.schema_name in D.COMPRESSED_SCHEMAS
                        )
                        if img.stamp_ns != stamp:
                            raise D.FrameError(f"stamp {img.stamp_ns}, walk 1 read {stamp}")
                    except Exception as exc:  # noqa: BLE001 - recorded; the frame is skipped
                        if index not in changed:
                            changed.add(index)
                            problems.append(
                                Problem(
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
                            pool.submit(
                                encode_frame,
                                job,
                                opts.png_compression,
                                opts.ingest.max_image_pixels,
                            )
                        )
                        drain(2 * opts.threads + 2)
                drain(0)
                for index in changed:
                    pending.pop(index, None)
                    summary.skipped += 1
                for job in pending.values():  # a message that walk 1 read and walk 2 did not
                    summary.skipped += 1
                    problems.append(
                        Problem(
                            "frame",
                            "message vanished on the second read",
                            job.colour_topic,
                            job.stamp_ns,
                        )
                    )
                if opts.strict and problems:
                    raise strict_failure(path, problems)
                if batch:
                    part.write_rows(batch)
                summary.frames = part.rows
                if not summary.frames:  # every paired frame was broken: the stored part stays
                    raise _NotWritten(f"no frame could be ingested ({summary.skipped} broken)")
                broken = summary.skipped > 0 or any(
                    p.level in ("frame", "damage") for p in problems
                )
                refused = stored.refuse(written, broken)
                if refused:  # a damaged copy: its part is not written, the earlier one stays
                    raise _NotWritten(refused)
        except _NotWritten as exc:
            reason = f"{path}: {exc}"
            if not opts.strict:
                storage.replace(
                    INGEST_ERRORS,
                    sha,
                    error_rows([*problems, Problem("recording", reason)], path, stem, sha, facts),
                )
            raise RecordingError(reason) from None
        # the new part is in place: the earlier bytes of this recording go (a crash before this
        # leaves both parts, as a rerun would find and fix them)
        for old in stored.earlier:
            storage.delete_key(FRAMES, old)
        summary.replaced = sorted(stored.earlier)
        here = (facts["cultivar"], facts["trip"], stem)
        # their ground truth follows the frames (it once stayed behind: sweep 13, U2/U6)
        move_truth(storage, stored.homes, here, written)
        summary.notes = [
            *plan.streams.passed_over,
            # `ingest --trip` (or --cultivar, or a copy under another name) of bytes stored
            # elsewhere moves them: once unsaid
            *(moved_note(home, here) for home in sorted(stored.homes - {here})),
            *stored.notes(stem, written, summary.labels_kept, relabel),
            *missing_facts_note(facts),
        ]
        summary.labels_dropped = 0 if relabel else stored.dropped(labelled)
        summary.labels_removed = len(set(stored.labels) - labelled) if relabel else 0
        skipped = skipped_masks(annotations.masks, written, problems, opts.ingest.pair_tolerance_ns)
        if skipped:  # they match a frame, one skipped as damaged: not "match no frame"
            unmatched = [p for p in unmatched if p not in skipped]
            summary.annotations_unmatched = len(unmatched)
            summary.annotations_unmatched_files = unmatched[:SHOWN_FILES]
            summary.annotations_skipped = len(skipped)
            summary.annotations_skipped_files = sorted(skipped)[:SHOWN_FILES]
        summary.errors = len(problems)
        labels = [p for p in problems if p.level == "labels"]
        summary.label_problems = len(labels)
        summary.label_problem_reasons = [p.reason for p in labels[:SHOWN_FILES]]
        storage.replace(INGEST_ERRORS, sha, error_rows(problems, path, stem, sha, facts))
        drop_stale_errors(storage, sha, shown, stem, facts, stored.earlier)
        summary.seconds = time.perf_counter() - t0
        return summary


def missing_facts_note(facts: Mapping[str, str | None]) -> list[str]:
    """A note for the trip facts that neither the recording nor the command gave: stored
    without them (a ROS 1 bag has no metadata: sweep 13, U4, its report listed no site, no
    date, unsaid)."""
    missing = [k for k in ("site", "date") if not facts.get(k)]
    if not missing:
        return []
    return [
        f"its metadata names no {' and no '.join(missing)} (a ROS 1 bag names none): stored "
        f"without; give {' and '.join('--' + k for k in missing)} to record them"
    ]


def moved_note(was: tuple[str, str, str], here: tuple[str, str, str]) -> str:
    """What ingest says of the same bytes stored before as `was` (cultivar, trip, name)."""
    what = []
    if was[:2] != here[:2]:
        what.append(f"moved from {was[0]}/{was[1]} to {here[0]}/{here[1]}")
    if was[2] != here[2]:
        what.append(f"renamed from {was[2]} to {here[2]}")
        if isinstance(was[2], str) and nfc(was[2]) == nfc(here[2]):  # alike (sweep 22, D5)
            what[-1] += f" (one name in another Unicode form: {unicode_form(here[2])} now)"
    return " and ".join(what) + " (the same bytes are one recording; its splits and truth follow)"


@contextmanager
def recording_lock(storage: Storage, sha: str, facts: Mapping, stem: str) -> Iterator[None]:
    """The locks of one recording: of its name in its cultivar and trip (`name_lock`), then of
    its bytes (`sha`: their sha256, the key of their frames part),
    ``<root>/datasets/.locks/frames-<sha256>.lock``. An ingest holds them from reading what is
    stored to the commit of its part, so that two ingests of one file take turns (the second
    keeps the first's labels), as do two files of one name (the second replaces the first: both
    were once kept, two recordings of one name), while other files go on in parallel. Always
    in that order (no two runs wait for each other), before the frames dataset's own commit
    lock, never while holding it."""
    with storage.lock(DATASETS, name_lock(facts["cultivar"], facts["trip"], stem)):
        with storage.lock(DATASETS, f"{FRAMES}-{sha}"):
            yield


def name_lock(cultivar: str, trip: str, name: str) -> str:
    """The lock name of a recording's or an image's name in its cultivar and trip (a digest:
    names may hold any character)."""
    key = "\0".join((cultivar, trip, nfc(name))).encode()
    return f"{FRAMES}-name-{hashlib.sha256(key).hexdigest()[:32]}"


def skipped_masks(
    masks: Mapping[int, str], written: set[int], problems: list[Problem], tolerance_ns: int
) -> set[str]:
    """The masks (stamp -> path) of frames not written because a message of theirs was skipped
    as damaged: a frame problem at the mask's stamp (its depth: within the pairing tolerance)."""
    stamps = sorted({p.stamp_ns for p in problems if p.level == "frame" and p.stamp_ns is not None})
    out = set()
    for stamp, path in masks.items():
        if stamp in written or not stamps:
            continue
        i = bisect.bisect_left(stamps, stamp - tolerance_ns)
        if i < len(stamps) and stamps[i] <= stamp + tolerance_ns:
            out.add(path)
    return out


class _NotWritten(Exception):
    """Raised inside the frames writer: its part is dropped, the dataset left as it was."""


@dataclass
class StoredFrames:
    """What the frames dataset already holds of a recording about to be ingested (again).

    - `labels`: the labelled frames of the same bytes, stamp -> labels: kept by an ingest without
      an annotation folder for the recording (labels change only with annotations);
    - `earlier`: other bytes of the same recording, by its identity (cultivar, trip and name,
      NFC): sha256 -> their stamps; the new part replaces them (a re-export, a fixed copy);
    - `earlier_labels`: their labelled frames, stamp -> (sha256 of the stored colour, labels):
      kept for a new frame of that stamp with the very same colour bytes (the same frame);
    - `problems`: stored parts that do not read (their labels cannot be kept);
    - `homes`: the (cultivar, trip, name)s the same bytes are stored under (the new part moves
      them).
    """

    labels: dict[int, bytes] = field(default_factory=dict)
    earlier: dict[str, set[int]] = field(default_factory=dict)
    earlier_labels: dict[int, tuple[bytes, bytes]] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    homes: set[tuple[str, str, str]] = field(default_factory=set)
    image_named: bool = False  # an image of this name is stored in the cultivar and trip

    def labels_for(self, row: dict) -> bytes | None:
        stamp = row["stamp_ns"]
        if stamp in self.labels:
            return self.labels[stamp]
        hit = self.earlier_labels.get(stamp)
        if hit is not None and hashlib.sha256(row["colour"]).digest() == hit[0]:
            return hit[1]
        return None

    def refuse(self, written: set[int], incomplete: bool) -> str | None:
        """Why the new part must not replace the earlier bytes, or None: a damaged copy (or one
        with broken frames) lacking frames the earlier bytes have would lose them. A clean file
        replaces whatever it is (another recording under the name, a trimmed one)."""
        if not self.earlier or not incomplete:
            return None
        before = set().union(*self.earlier.values())
        lost = before - written
        if not lost:
            return None
        return (
            f"damaged or with broken frames, these bytes hold {len(before) - len(lost)} of the "
            f"{len(before)} frames stored from the earlier bytes of this recording "
            f"({', '.join(k[:12] for k in sorted(self.earlier))}): they do not replace them, "
            "the earlier part is kept (ingest a sound copy, or give this file another name to "
            "keep both)"
        )

    def dropped(self, labelled: set[int]) -> int:
        """Labelled frames of the earlier bytes that are not labelled now (not in the new bytes,
        or with other colour): their labels go with the earlier part."""
        return len(set(self.earlier_labels) - labelled)

    def notes(self, stem: str, written: set[int], kept: int, relabel: bool) -> list[str]:
        out = []
        if self.earlier:
            before = set().union(*self.earlier.values())
            gone = len(before - written)
            out.append(
                f"replaces the earlier bytes of {stem} "
                f"({', '.join(k[:12] for k in sorted(self.earlier))}: {len(before)} frame(s)"
                + (f", {gone} of them not in these bytes" if gone else "")
                + ")"
            )
        if kept:
            out.append(
                f"kept the labels of {kept} frame(s) already stored "
                + (
                    "(their masks in the annotation folder do not read)"
                    if relabel
                    else "(no annotation folder for this recording)"
                )
            )
        return out


def stored_frames(storage: Storage, sha: str, stem: str, facts: dict) -> StoredFrames:
    """`StoredFrames` of the recording `stem` with content `sha256` and its trip `facts`. Reads
    the recording column of the trip's parts and, of this recording's parts only, the stamps,
    labels and colour (the labels of frames that come again unlabelled are kept). A part that
    does not read is passed over (the same bytes' one is a problem: its labels are lost); this
    ingest rewrites it."""
    out = StoredFrames()
    dataset = storage.dataset(FRAMES)
    if not dataset.files:
        return out
    name = f"{sha}.parquet"
    want = nfc(stem)
    for fragment in dataset.get_fragments():
        if fragment.path.rsplit("/", 1)[-1] != name:
            continue
        try:
            t = fragment.to_table(
                columns=["stamp_ns", "labels", "cultivar", "trip", "recording"],
                schema=dataset.schema,
            )
            if t.num_rows:
                out.homes.add(
                    tuple(t.column(c)[0].as_py() for c in ("cultivar", "trip", "recording"))
                )
            for stamp, labels in zip(
                t.column("stamp_ns").to_pylist(), t.column("labels").to_pylist(), strict=True
            ):
                if labels is not None:
                    out.labels[stamp] = labels
        except FileNotFoundError:
            continue  # moved or replaced by a concurrent run since the listing: not damaged
        except (pa.ArrowException, OSError) as exc:
            out.problems.append(
                Problem(
                    "labels",
                    f"the stored part {storage.location(fragment.path)} of these bytes does not "
                    f"read ({exc}): the labels it held, if any, are not kept",
                )
            )
    in_trip = partition_filter(facts["cultivar"], facts["trip"])
    for fragment in dataset.get_fragments(filter=in_trip):
        key = fragment.path.rsplit("/", 1)[-1][: -len(".parquet")]
        if key == sha:
            continue
        try:
            names = fragment.to_table(columns=["recording", "source"], schema=dataset.schema)
            named = {
                src == "images"
                for n, src in zip(
                    names.column("recording").to_pylist(),
                    names.column("source").to_pylist(),
                    strict=True,
                )
                if nfc(n or "") == want
            }
            # an image of ingest-images with the recording's stem is another thing, but a
            # split is known by the name: the two would share one (sweep 19, A3)
            out.image_named = out.image_named or True in named
            if False not in named:
                continue
            stamps = out.earlier.setdefault(key, set())
            for batch in fragment.to_batches(
                columns=["stamp_ns", "labels", "colour"],
                schema=dataset.schema,
                batch_size=_BATCH_ROWS,
            ):
                rows = batch.to_pylist()
                stamps.update(r["stamp_ns"] for r in rows)
                for r in rows:
                    if r["labels"] is not None:
                        digest = hashlib.sha256(r["colour"]).digest()
                        out.earlier_labels[r["stamp_ns"]] = (digest, r["labels"])
        except (pa.ArrowException, OSError):
            continue  # damaged: not known to be this recording's; `peduncle build` names it
    return out


def drop_stale_errors(
    storage: Storage, sha: str, file: str, stem: str, facts: dict, replaced: Iterable[str]
) -> int:
    """After a good ingest of `file` (recording `stem` of the trip in `facts`): remove the
    ingest_errors parts it makes stale, returns how many.

    - those of the earlier bytes it `replaced` (their frames are gone);
    - those of other bytes whose ingest failed as a whole (level ``recording``) for the same
      recording: the same name (NFC) in the same cultivar and trip. The name alone is not
      enough: two trips may both hold a ``run_000``, and one trip's fixed recording must not
      hide the other's failure. A failure that knew no cultivar or trip (the file could not be
      read so far, no metadata and no --cultivar) counts only when it came from the same path.
    """
    stale = set(replaced)
    try:
        rows = storage.read(
            INGEST_ERRORS,
            columns=["recording_sha256", "file", "recording", "cultivar", "trip"],
            filter=pc.field("level") == "recording",
        ).to_pylist()
    except DatasetError:
        rows = []  # a damaged ingest_errors part: `peduncle sql` names it
    trip = (facts["cultivar"], facts["trip"])
    want = nfc(stem)
    for r in rows:
        if r["recording_sha256"] == sha:
            continue
        if r["cultivar"] is None or r["trip"] is None:
            if r["file"] == file:
                stale.add(r["recording_sha256"])
        elif (r["cultivar"], r["trip"]) == trip and nfc(r["recording"] or "") == want:
            stale.add(r["recording_sha256"])
    return sum(storage.delete_key(INGEST_ERRORS, key) for key in sorted(stale))


def ingest_safely(
    path: str | Path,
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    progress: Callable[[int, int], None] | None = None,
    sha256: str | None = None,
    this_run: Mapping[str, str] | None = None,
) -> IngestSummary:
    """ingest_recording, with a failed recording returned as a summary instead of raised."""
    t0 = time.perf_counter()
    try:
        return ingest_recording(path, storage, opts, progress, sha256, this_run)
    except RecordingError as exc:
        return IngestSummary(
            file=shown_path(path),
            recording=recording_stem(shown_path(path)),
            status="failed",
            error=str(exc),
            errors=1,
            seconds=time.perf_counter() - t0,
        )


def hashes_and_repeats(
    files: Iterable[str | Path],
    storage: Storage | None = None,
    annotations: str | os.PathLike[str] | None = None,
) -> tuple[dict[str, str], dict[str, str]]:
    """({file: sha256} of the readable files, {repeat: kept}): each file whose bytes another
    file of `files` has -> the one of them that is ingested. A frames part is keyed by the
    content, so a second copy under another name (a backup, one file in two folders) would
    replace the first's rows and lose its labels. The one kept is the file named (NFC) as
    those bytes are already stored in `storage` (`stored_names`), else the first with an
    annotation folder in `annotations`, else the first of `files`: a backup that sorts first
    must not rename the stored recording, nor leave an annotation folder unapplied (sweep 14,
    V4; sweep 15, W4)."""
    hashes: dict[str, str] = {}
    same: dict[str, list[str]] = {}  # sha256 -> its files, in order
    for f in map(str, files):
        try:
            hashes[f] = sha = recording_sha256(f)
        except (RecordingError, OSError):
            continue  # its own ingest says what is wrong with it
        same.setdefault(sha, []).append(f)
    repeats = {}
    for sha, group in same.items():
        if len(group) < 2:
            continue
        stored = stored_names(storage, sha) if storage is not None else set()
        stems = {f: recording_stem(shown_path(f)) for f in group}
        kept = next(
            (f for f in group if nfc(stems[f]) in stored),
            next((f for f in group if annotation_folder(annotations, stems[f])), group[0]),
        )
        repeats.update({f: kept for f in group if f != kept})
    return hashes, repeats


def stored_names(storage: Storage, sha: str) -> set[str]:
    """The names (NFC) the bytes `sha` are stored under in the frames dataset (the recording
    column of that part alone); none when nothing is stored or the part does not read (its own
    ingest says so)."""
    try:
        names = storage.read_key(FRAMES, sha, ["recording"]).column("recording").unique()
    except (DatasetError, pa.ArrowException, OSError):
        return set()
    return {nfc(n) for n in names.to_pylist() if n is not None}


def duplicate_summary(
    path: str | Path, first: str | Path, annotations: str | os.PathLike[str] | None = None
) -> IngestSummary:
    """A file not ingested, as `first` has its bytes; its own annotation folder, if any, is not
    applied: said (sweep 15, W4: corrected masks under a duplicate's name were dropped)."""
    path, first = shown_path(path), shown_path(first)
    unused = annotation_folder(annotations, recording_stem(path))
    return IngestSummary(
        file=path,
        recording=recording_stem(path),
        status="duplicate",
        error=f"{path}: the same bytes as {first}: not ingested again "
        f"(its frames are recording {recording_stem(first)})"
        + (
            f"; its annotation folder {shown_path(unused)} is not applied (the folder of "
            f"{recording_stem(first)} is)"
            if unused
            else ""
        ),
    )


def ingest_paths(
    paths: Iterable[str | Path],
    storage: Storage,
    opts: IngestOptions = IngestOptions(),
    on_start: Callable[[Path], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_done: Callable[[IngestSummary], None] | None = None,
) -> list[IngestSummary]:
    """Every recording of `paths` (files or directories), each content once (`hashes_and_repeats`:
    of the files with the same bytes, the one named as they are stored, else the first); one
    failure never stops the rest. A given annotations folder that is not a directory raises
    (FileNotFoundError, NotADirectoryError) before anything is written."""
    check_annotations(opts.annotations)
    out = []
    files = expand_paths(paths)
    hashes, repeats = hashes_and_repeats(files, storage, opts.annotations)
    written: dict[str, str] = {}  # sha256 -> file, of this run
    for p in files:
        if on_start:
            on_start(p)
        try:
            if str(p) in repeats:
                s = duplicate_summary(p, repeats[str(p)], opts.annotations)
            else:
                s = ingest_safely(p, storage, opts, progress, hashes.get(str(p)), written)
                if s.status != "failed" and str(p) in hashes:
                    written[hashes[str(p)]] = shown_path(p)
        except OSError as exc:
            s = IngestSummary(
                file=shown_path(p),
                recording=recording_stem(shown_path(p)),
                status="failed",
                error=f"{shown_path(p)}: I/O error: {shown_path(str(exc))}",
                errors=1,
            )
        out.append(s)
        if on_done:
            on_done(s)
    return out


def stray_annotation_folders(
    annotations: str | os.PathLike[str] | None, stems: Iterable[str], storage: Storage
) -> list[str]:
    """The folders of `annotations` with masks (``*.png``) whose name (NFC) is no recording of
    `stems` (this ingest's) and none stored in the frames dataset: a typo, or masks of a
    recording never ingested. Their masks label nothing, so the caller reports them."""
    if annotations is None or not Path(annotations).is_dir():
        return []
    known = {nfc(s) for s in stems}
    try:
        stored = storage.read(FRAMES, columns=["recording"]).column("recording").unique()
        known |= {nfc(s) for s in stored.to_pylist()}
    except DatasetError:
        pass  # a damaged part: build names it; this ingest's recordings still count
    out = []
    for entry in sorted(Path(annotations).iterdir()):
        if entry.name.startswith(".") or nfc(entry.name) in known or not entry.is_dir():
            continue
        try:
            if any(p.suffix.lower() == ".png" for p in entry.iterdir()):
                out.append(str(entry))
        except OSError:
            continue  # unreadable: nothing of it can be a mask either

    return out
