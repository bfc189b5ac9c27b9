"""The field-trip run's decisions, as plain functions the flows call: what a trip's inputs are,
which recordings are new, which trips a run touched, which models to train and use.

A field trip on disk (what `peduncle simulate` writes, and what the robot's upload leaves in the
inbox): ``recordings/`` (MCAP files, rosbag2 folders, ROS 1 bags), optionally ``annotations/``
(label PNGs) and, for a simulated trip, ``ground_truth/*.parquet``. An inbox is one trip folder
or a folder of them (``<inbox>/<trip>/...``), so the nightly run finds every uploaded trip.
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import pyarrow.compute as pc

from . import artefacts, detectors
from .config import PipelineConfig
from .datasets import FRAMES
from .ingest.plan import annotation_folder, annotation_index
from .ingest.recordings import (
    ROSBAG2_METADATA,
    expand_paths,
    find_recordings,
    is_recording_name,
    recording_stem,
)
from .names import check_slug, listed, shown_path, utf8_path
from .recording.bags import recording_sha256
from .recording.reader import RecordingError
from .storage import Storage


@dataclass(frozen=True)
class TripInputs:
    recordings: tuple[str, ...]
    annotations: str | None
    ground_truth: str | None
    # the trip folder's name in an inbox of trips (it names the trip); None: a trip folder given
    # directly or loose paths, whose recordings name their trip themselves
    name: str | None = None
    folder: str | None = None


def _is_recording(p: Path) -> bool:
    """At a trip folder's top level (a folder of trips holds recordings only deeper down)."""
    return (p.is_file() and is_recording_name(p.name)) or (p / ROSBAG2_METADATA).is_file()


def is_trip_folder(folder: Path) -> bool:
    """A trip folder holds recordings/ (and maybe annotations/, ground_truth/), or recordings
    directly."""
    if (folder / "recordings").is_dir():
        return True
    return any(_is_recording(p) for p in folder.iterdir())


# a trip folder's own parts: never trips of an inbox themselves
TRIP_PARTS = ("recordings", "annotations", "ground_truth")


def _trip_recordings(folder: Path, skip: Collection[Path] = ()) -> list[Path]:
    """Every recording under a trip folder but in annotations/, ground_truth/, hidden entries
    and `skip`: recordings/, and what lies beside it or deeper (``usb/recordings/...``), once
    passed over unsaid."""
    if (folder / ROSBAG2_METADATA).is_file():
        return [folder]  # the folder is one rosbag2 recording
    found: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or entry.name in TRIP_PARTS[1:] or entry in skip:
            continue
        if entry.is_dir():  # a folder named like a recording, and empty: ingest says so
            found += find_recordings(entry) or ([entry] if is_recording_name(entry.name) else [])
        elif is_recording_name(entry.name):  # a FIFO or a dangling link too: ingest reports it
            found.append(entry)
    return found


def _nested_trip(folder: Path, recordings: list[Path]) -> Path | None:
    """A folder inside trip folder `folder` with annotations/ or ground_truth/ of its own beside
    some of the recordings: another trip folder, whose labels and truth would not be read."""
    for p in recordings:
        for up in p.parents:
            if up == folder or folder not in up.parents:
                break
            if any((up / part).is_dir() for part in TRIP_PARTS[1:]):
                return up
    return None


def _trip(
    folder: Path, name: str | None, annotations=None, ground_truth=None, found=None
) -> TripInputs:
    """A trip folder's inputs; `found`: its recordings, if listed already."""
    found = _trip_recordings(folder) if found is None else found
    if (nested := _nested_trip(folder, found)) is not None:
        # once its recordings were read into this trip, its masks and truth passed over
        raise ValueError(
            f"trip folder {folder} holds another trip folder, {nested} (with annotations/ or "
            "ground_truth/ of its own, which would not be read): move it beside the trip folder"
        )
    files = tuple(str(f) for f in found)
    if annotations is None and (folder / "annotations").is_dir():
        annotations = str(folder / "annotations")
    if ground_truth is None and (folder / "ground_truth").is_dir():
        ground_truth = str(folder / "ground_truth")
    return TripInputs(files, annotations, ground_truth, name, str(folder))


# names a trip folder's annotations/ or ground_truth/ is given by mistake (lowercase, without
# `_`, `-` and spaces): a real run's `annotation/` and `ground_truths/` left the trip unlabelled
# and without truth, exit 0, said only as INFO "has no annotations yet" (sweep 11)
NEAR_MISSES = {
    "annotations": ("annotations", "annotation", "masks", "mask", "labels", "label"),
    "ground_truth": ("groundtruth", "groundtruths", "gt", "truth", "truths"),
}
ARCHIVES = (".zip", ".tar", ".tar.gz", ".tgz", ".tar.bz2", ".tar.xz", ".7z", ".rar")
LAYOUT = {
    "annotations": "annotations/<recording stem>/<stamp_ns>.png",
    "ground_truth": "ground_truth/<recording stem>.parquet",
}
_COUNT_AT_MOST = 10_000  # files looked at in a folder not read, to say what it holds


def _part_of(name: str) -> str | None:
    """The trip part (annotations, ground_truth) a folder or archive name looks meant for."""
    key = name.lower().replace("_", "").replace("-", "").replace(" ", "")
    return next((part for part, names in NEAR_MISSES.items() if key in names), None)


def _labels_or_truth(folder: Path) -> tuple[int, int]:
    """(PNG files, Parquet files) under `folder`, counting up to `_COUNT_AT_MOST` files."""
    png = parquet = 0
    for n, p in enumerate(folder.rglob("*")):
        if n >= _COUNT_AT_MOST:
            break
        suffix = p.suffix.lower()
        png += suffix == ".png"
        parquet += suffix == ".parquet"
    return png, parquet


def _misnamed_parts(folder: Path) -> list[str]:
    """Notes on what of a trip folder is not read though it looks like labels or truth: folders
    named like its annotations/ or ground_truth/ but not exactly (`Annotations/`,
    `annotation/`, `masks/`, `gt/`, `ground_truths/`), archives of them (`annotations.zip`),
    and any other folder holding PNG or Parquet files but no recordings. Once passed over
    unsaid, their labels and truth unread. (`Recordings/` and the like are not said: the
    recordings anywhere in a trip folder are read.)"""
    notes = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name in TRIP_PARTS:
            continue
        if p.is_file():
            lower = p.name.lower()
            ext = next((e for e in ARCHIVES if lower.endswith(e)), None)
            if ext is not None and (part := _part_of(p.name[: -len(ext)])) is not None:
                notes.append(
                    f"{p}: an archive, not read as {part}/: unpack it into {folder / part} "
                    f"({LAYOUT[part]})"
                )
            continue
        if not p.is_dir():
            continue
        part = _part_of(p.name)
        if part is not None:
            there = " (which is there too)" if (folder / part).is_dir() else ""
            notes.append(
                f"{p}: not read as {part}/{there} (a trip folder's {part} must be named exactly "
                f"so: {LAYOUT[part]})"
            )
            continue
        if find_recordings(p):
            continue  # its recordings are read (`_trip_recordings`)
        png, parquet = _labels_or_truth(p)
        if png or parquet:
            held = " and ".join(
                f"{n} {kind} file(s)" for n, kind in ((png, "PNG"), (parquet, "Parquet")) if n
            )
            notes.append(
                f"{p}: holds {held} but no recordings: not read (a trip folder reads "
                f"{LAYOUT['annotations']} and {LAYOUT['ground_truth']})"
            )
    return notes


def _scan_inbox(
    root: Path, annotations: str | None = None, ground_truth: str | None = None
) -> tuple[list[TripInputs], list[str]]:
    """The trips of an inbox and what of it is not read (with why); `annotations` and
    `ground_truth` are those of an inbox that is one trip folder."""
    if not root.is_dir():
        raise FileNotFoundError(f"inbox {root}: no such directory")
    # each subfolder's recordings listed once: whether it is a trip (a trip folder, or
    # recordings deeper down), then what the trip reads
    recordings_of = {
        p: _trip_recordings(p)
        for p in sorted(root.iterdir())
        if p.is_dir()
        and not p.name.startswith(".")
        and p.name not in TRIP_PARTS
        and not (p / ROSBAG2_METADATA).is_file()
    }
    subs = [p for p, found in recordings_of.items() if found or is_trip_folder(p)]
    if not subs:
        if not is_trip_folder(root):
            return [], []
        return [_trip(root, None, annotations, ground_truth)], _misnamed_parts(root)
    # both recordings of its own and trip folders: once read as one trip (every trip folder's
    # labels and truth passed over), or with an empty recordings/ as a trip with nothing new
    own = _trip_recordings(root, skip=subs)
    if own:
        raise ValueError(
            f"inbox {root} holds recordings of its own ("
            + listed([shown_path(str(p)) for p in own])
            + f") and trip folders ({', '.join(p.name for p in subs[:3])}): move the "
            "recordings into a trip folder, or give one trip folder as the inbox"
        )
    notes = []
    real = {p.resolve(): p for p in subs if not p.is_symlink()}
    trips = []
    for sub in subs:
        target = real.get(sub.resolve())
        if sub.is_symlink() and target is not None:  # `latest -> 2026-03-16`
            notes.append(
                f"{sub}: a link to trip folder {target.name} of this inbox: read once, as "
                f"{target.name} (once its recordings moved into a trip named {sub.name})"
            )
            continue
        if sub.is_symlink() and any(r.is_relative_to(sub.resolve()) for r in real):
            # `all -> .`: once every trip's recordings were read into a trip named `all`
            notes.append(f"{sub}: a link to a folder that holds this inbox's trips: not read")
            continue
        check_slug("trip folder", sub.name)
        trips.append(_trip(sub, sub.name, found=recordings_of[sub]))
        notes += _misnamed_parts(sub)
    return trips, notes


def find_trips(
    inbox: str | None = None,
    paths: list[str] | None = None,
    annotations: str | None = None,
    ground_truth: str | None = None,
) -> list[TripInputs]:
    """The trips of a run. `inbox` is a trip folder (``recordings/``, ``annotations/``,
    ``ground_truth/``, or recordings directly) or a folder of trip folders,
    ``<inbox>/<trip>/...``, each named by its folder; an empty inbox has no trips. `paths`:
    recordings given directly (one trip, with `annotations` and `ground_truth`). What of the
    inbox is not read is `passed_over`'s."""
    if not inbox and not paths:
        raise ValueError("give an inbox directory or recording paths")
    trips = []
    if inbox:
        trips += _scan_inbox(Path(inbox), annotations, ground_truth)[0]
    if paths:
        files = tuple(str(f) for f in expand_paths(paths))
        trips.append(TripInputs(files, annotations, ground_truth))
    return trips


def passed_over(inbox: str | None) -> list[str]:
    """What of `inbox` a run does not read, each with why (the run warns of each)."""
    return _scan_inbox(Path(inbox))[1] if inbox else []


def _ingested(storage: Storage) -> dict[str, str]:
    """recording_sha256 -> trip of every ingested recording."""
    if not storage.keys(FRAMES):
        return {}
    t = storage.read(FRAMES, columns=["recording_sha256", "trip"])
    return dict(zip(t.column(0).to_pylist(), t.column(1).to_pylist(), strict=True))


UNREADABLE = "unreadable"  # the hash of what is no recording file (a FIFO, a dangling link)


def content_hashes(files: tuple[str, ...]) -> dict[str, str]:
    """file -> sha256 of its bytes (what the frames dataset keys recordings by); `UNREADABLE`
    for an entry that cannot be read (it is then new: ingest records it as failed)."""
    out = {}
    for f in files:
        try:
            out[f] = recording_sha256(f)
        except RecordingError:
            out[f] = UNREADABLE
    return out


def stored_trips(storage: Storage, hashes: dict[str, str]) -> dict[str, str]:
    """file -> the trip its bytes are ingested into, for the files of {file: sha256} that are
    (the others are new; a rerun after a crash goes on with them)."""
    done = _ingested(storage)
    return {f: done[sha] for f, sha in hashes.items() if sha in done}


def trip_has_frames(storage: Storage, trip: str) -> bool:
    return storage.read(FRAMES, columns=["trip"], filter=pc.field("trip") == trip).num_rows > 0


@dataclass(frozen=True)
class Retired:
    metrics_parts: int  # (model, split) figures dropped
    files: tuple[str, ...]  # reports and exports removed


def retire_trip(storage: Storage, cfg: PipelineConfig, trip: str) -> Retired:
    """A trip left without recordings (all moved to other trips, or re-ingested under another
    name): its figures, reports and exports go, as they describe data that is elsewhere now,
    and the index and trend pages are written without it."""
    from . import evaluation, report
    from .export import remove_exports

    dropped = evaluation.drop_trip(storage, trip)
    pages = report.remove_reports(storage, cfg, trip).html
    files = tuple(pages + remove_exports(storage, trip))
    for folder in (storage.report_path(trip), storage.export_path(trip)):
        storage.delete_empty_folders(folder)  # once left behind, empty
    return Retired(dropped, files)


def left_behind(storage: Storage, trip: str) -> bool:
    """Whether `trip` has no frames but figures, reports or exports of its own (what
    `retire_trip` removes)."""
    from .datasets import METRICS

    if trip_has_frames(storage, trip):
        return False
    metrics = (
        storage.keys(METRICS)
        and storage.read(METRICS, columns=["trip"], filter=pc.field("trip") == trip).num_rows
    )
    folders = (storage.report_path(trip), storage.export_path(trip))
    return bool(metrics) or any(storage.list_dir(f) for f in folders)


def relabelled(storage: Storage, hashes: dict[str, str], annotations: str | None) -> list[str]:
    """The ingested recordings of {file: sha256} whose annotations differ from what their
    frames hold: labels that arrived (or changed, or were removed) after the recording was
    ingested. Only a recording with its own annotation folder (`annotation_folder`: by name in
    NFC, as ingest) is compared: a run without annotations, or a folder not yet filled, leaves
    the labels as they are."""
    if not annotations or not hashes:
        return []
    # the folder as ingest finds it: its name in Unicode NFC (a folder copied from macOS is in
    # NFD); once its exact name only, so relabelled masks in an NFD folder were never seen
    by_sha = {
        sha: f
        for f, sha in hashes.items()
        if annotation_folder(annotations, recording_stem(f)) is not None
    }
    if not by_sha or not storage.keys(FRAMES):
        return []
    rows = storage.read(
        FRAMES,
        columns=["recording_sha256", "stamp_ns", "labels"],
        filter=pc.field("recording_sha256").isin(list(by_sha)),
    ).to_pylist()
    stored: dict[str, dict[int, bytes | None]] = {}
    for r in rows:
        stored.setdefault(r["recording_sha256"], {})[r["stamp_ns"]] = r["labels"]
    out = []
    for sha, frames in stored.items():
        files = annotation_index(annotations, recording_stem(by_sha[sha]))
        now = {s: Path(files[s]).read_bytes() if s in files else None for s in frames}
        if now != frames:  # ingest stores the mask file's bytes as they are
            out.append(by_sha[sha])
    return sorted(out)


# the trip facts a run's --site/--date fill in where a stored recording's frames have none (it
# names none, and none was given when it was ingested); a stored cultivar is never missing
FILLABLE = ("site", "date")
STORED_FACTS = ("cultivar", "trip", "site", "date", "robot")


def stored_facts(storage: Storage, hashes: dict[str, str]) -> dict[str, dict[str, str | None]]:
    """file -> the trip facts (`STORED_FACTS`) its stored frames carry, for the files of
    {file: sha256} that are ingested (a recording's frames all carry the same)."""
    shas = sorted(set(hashes.values()) - {UNREADABLE})
    if not shas or not storage.keys(FRAMES):
        return {}
    rows = storage.read(
        FRAMES,
        columns=["recording_sha256", *STORED_FACTS],
        filter=pc.field("recording_sha256").isin(shas),
    ).to_pylist()
    by_sha: dict[str, dict[str, str | None]] = {}
    for r in rows:
        by_sha.setdefault(r.pop("recording_sha256"), r)
    return {f: by_sha[sha] for f, sha in hashes.items() if sha in by_sha}


def to_fill(
    facts: Mapping[str, Mapping[str, str | None]], given: Mapping[str, str | None]
) -> dict[str, dict[str, str]]:
    """file -> {fact: value} of the `given` facts (--site, --date) that its stored `facts` lack
    (null or empty): sweep 14, V3, a run's --site/--date were passed over unsaid for a recording
    ingested earlier without them, as it was planned as already ingested."""
    out = {}
    for f, stored in facts.items():
        missing = {k: given[k] for k in FILLABLE if given.get(k) and not stored.get(k)}
        if missing:
            out[f] = missing
    return out


@dataclass(frozen=True)
class TripPlan:
    """What a run does with one trip's inputs (JSON-able, for the flow's tasks)."""

    name: str | None
    folder: str | None
    recordings: list[str]
    hashes: dict[str, str]  # file -> sha256
    unnamed: dict[str, str]  # shown_path -> sha256 of each file whose name is not UTF-8
    new: list[str]  # not ingested yet
    relabel: list[str]  # ingested, but their annotations changed since
    done: list[str]  # ingested before (relabel and fill included)
    stored_in: dict[str, str]  # file -> the trip it is ingested into, for each of `done`
    annotations: str | None
    ground_truth: str | None
    # file -> {fact: value} of the run's --site/--date its stored frames lack, for each of `done`
    # but relabel: ingested again (the same bytes: their labels kept) to fill them in
    fill: dict[str, dict[str, str]] = field(default_factory=dict)
    # file -> its stored trip facts (`STORED_FACTS`), for each of `done`, when the run gives any
    stored_facts: dict[str, dict[str, str | None]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def plan_trip(
    storage: Storage, trip: TripInputs, given: Mapping[str, str | None] | None = None
) -> TripPlan:
    """`given`: the run's trip facts for recordings that name none (--cultivar, --site,
    --date); a stored recording whose frames lack the site or date given is ingested again."""
    # a file name that is not UTF-8 cannot travel in a flow's parameters: the flow records it
    # (`recordings.record_unnamed`) under its shown name and goes on with the others
    named = tuple(f for f in trip.recordings if utf8_path(f))
    unnamed = content_hashes(tuple(f for f in trip.recordings if not utf8_path(f)))
    hashes = content_hashes(named)  # read each file once
    stored = stored_trips(storage, hashes)
    done = [f for f in hashes if f in stored]
    relabel = relabelled(storage, {f: hashes[f] for f in done}, trip.annotations)
    given = {k: v for k, v in (given or {}).items() if v}
    facts = stored_facts(storage, {f: hashes[f] for f in done}) if given else {}
    fill = to_fill({f: s for f, s in facts.items() if f not in relabel}, given)
    return TripPlan(
        trip.name,
        trip.folder,
        list(named),
        hashes,
        {shown_path(f): sha for f, sha in unnamed.items()},
        [f for f in hashes if f not in stored],
        relabel,
        done,
        stored,
        trip.annotations,
        trip.ground_truth,
        fill,
        facts,
    )


def kept_values(plans: list[TripPlan], given: Mapping[str, str | None]) -> list[str]:
    """A note per fact given (--cultivar, --site, --date) that stored recordings of the run
    (but those ingested again with new labels) carry another value of: they keep theirs, as
    the options are for the recordings that name none."""
    notes = []
    for name in ("cultivar", "site", "date"):
        value = given.get(name)
        if not value:
            continue
        shas = {
            p.hashes[f]
            for p in plans
            for f, stored in p.stored_facts.items()
            if f not in p.relabel and stored.get(name) and stored[name] != value
        }
        if shas:
            notes.append(
                f"--{name} {value}: {len(shas)} recording(s) already stored keep their own "
                f"{name} (`peduncle ingest FILE --{name} ...` changes it)"
            )
    return notes


def fill_ingests(plan: TripPlan) -> list[dict]:
    """The ingests that fill in the plan's `fill`, one per set of stored facts: {paths,
    cultivar, site, trip, facts_if_missing}. Each recording keeps its stored cultivar, trip
    and site (as overrides) and its stored date and robot (ingest takes no override of them:
    as facts for recordings that name none), and gets the given facts it lacks; no
    annotations, so the stored labels stay."""
    groups: dict[str, dict] = {}
    for f, missing in plan.fill.items():
        stored = plan.stored_facts[f]
        if_missing = {k: v for k in ("date", "robot") if (v := stored.get(k))} | missing
        args = {
            "cultivar": stored["cultivar"],
            "site": stored.get("site") or None,
            "trip": stored["trip"],
            "facts_if_missing": if_missing,
        }
        group = groups.setdefault(json.dumps(args, sort_keys=True), {"paths": [], **args})
        group["paths"].append(f)
    return list(groups.values())


def fill_reason(missing: Mapping[str, str]) -> str:
    """Why a stored recording is ingested again: the facts its frames lack."""
    given = ", ".join(f"--{k} {v}" for k, v in missing.items())
    return f"its stored frames have no {', '.join(missing)}: filled in from {given}"


def read_once(plans: list[TripPlan]) -> tuple[list[TripPlan], list[str]]:
    """The plans with each new recording's bytes ingested by one trip of the run: the one whose
    folder really holds the file (not through a link), else the first (a copy of a trip folder
    under another name, or a link into another trip folder, once moved its recordings into the
    later trip: the plans were made before either was ingested); a note per copy passed over."""

    def holds(p: TripPlan, f: str) -> bool:
        return p.folder is not None and Path(os.path.realpath(f)).is_relative_to(
            os.path.realpath(p.folder)
        )

    owner: dict[str, tuple[int, bool]] = {}  # sha256 -> (the plan that reads it, holds it)
    for i, p in enumerate(plans):
        for f in p.new:
            if p.hashes[f] == UNREADABLE:  # no bytes to compare: each is ingested (and fails)
                continue
            prev = owner.get(p.hashes[f])
            if prev is None or (not prev[1] and holds(p, f)):
                owner[p.hashes[f]] = (i, holds(p, f))
    notes, out = [], []
    for i, p in enumerate(plans):
        again = [f for f in p.new if owner.get(p.hashes[f], (i,))[0] != i]
        for f in again:
            trip = plans[owner[p.hashes[f]][0]].name or "(its recordings' trip)"
            notes.append(
                f"{f}: the same bytes as a recording of trip {trip} in this run: read once, "
                f"into {trip}"
            )
        out.append(replace(p, new=[f for f in p.new if f not in again]))
    # a stored recording in two trips of the run: filled in once (not at all if relabelled)
    seen = {p.hashes[f] for p in out for f in p.relabel}
    for i, p in enumerate(out):
        fill = {}
        for f, missing in p.fill.items():
            if p.hashes[f] not in seen:
                seen.add(p.hashes[f])
                fill[f] = missing
        out[i] = replace(p, fill=fill)
    return out, notes


def trips_of(storage: Storage, hashes: dict[str, str]) -> list[str]:
    """The trips the given recordings ({file: sha256}) were ingested into."""
    done = _ingested(storage)
    return sorted({done[s] for s in hashes.values() if s in done})


def cultivar_trips(storage: Storage, cultivar: str) -> list[str]:
    if not storage.keys(FRAMES):
        return []
    t = storage.read(FRAMES, columns=["cultivar", "trip"]).to_pylist()
    return sorted({r["trip"] for r in t if r["cultivar"] == cultivar})


def kept_elsewhere(plan: TripPlan, trip: str | None) -> dict[str, str]:
    """file -> its trip, for the plan's files already ingested into another trip than `trip`
    (the trip this run puts the plan's recordings in) that stay there: the same bytes are one
    recording, kept where they were first ingested. A relabelled one is ingested again, into
    `trip`, and moves."""
    if trip is None:
        return {}
    return {f: t for f, t in plan.stored_in.items() if t != trip and f not in plan.relabel}


def moved_by_labels(plan: TripPlan, trip: str | None) -> dict[str, str]:
    """file -> the trip it leaves, for the plan's relabelled files stored in another trip than
    `trip`: ingested again with the new labels, they move into `trip` (once unsaid, while the
    unchanged ones were warned of as kept)."""
    if trip is None:
        return {}
    return {f: plan.stored_in[f] for f in plan.relabel if plan.stored_in.get(f) not in (None, trip)}


@dataclass(frozen=True)
class ModelSpec:
    kind: str
    cultivar: str = "all"
    train_frames: int | None = None

    @property
    def name(self) -> str:
        return detectors.model_name(self.kind, self.cultivar, self.train_frames)


def model_specs(
    kinds: list[str] | None,
    cultivar: str = "all",
    train_frames: list[int] | None = None,
    size_kinds: list[str] | None = None,
) -> list[ModelSpec]:
    """Each kind (default: the registry's default detectors) on every training frame, plus each
    of `size_kinds` (default: the same kinds) at each of `train_frames` (the training-set-size
    comparison, e.g. MiniInception at 41 and 74 frames)."""
    kinds = [detectors.get(k).kind for k in kinds or detectors.default_kinds()]
    sized = [detectors.get(k).kind for k in size_kinds] if size_kinds else kinds
    specs = [ModelSpec(k, cultivar) for k in kinds]
    specs += [ModelSpec(k, cultivar, n) for n in train_frames or [] for k in sized]
    return specs


def to_train(storage: Storage, specs: list[ModelSpec], retrain: bool) -> list[ModelSpec]:
    """The models to train now: all of them when asked, else those with no version yet."""
    return [s for s in specs if retrain or artefacts.resolve(storage, s.name) is None]


def latest_model(storage: Storage, kind: str, cultivar: str) -> str | None:
    """The name of the model to use for `cultivar`: its own if trained, else the all-cultivar
    one; None if neither exists."""
    ref = detectors.latest_for_cultivar(storage, kind, cultivar)
    return ref.split("@")[0] if ref else None


def models_for(storage: Storage, specs: list[ModelSpec], cultivar: str) -> list[str]:
    """The model to use for `cultivar` of each spec's kind (`latest_model`); ValueError naming
    the kinds with none (and what would do)."""
    names = [latest_model(storage, s.kind, cultivar) for s in specs]
    missing = [s.kind for s, n in zip(specs, names, strict=True) if n is None]
    if missing:
        have = [s.kind for s, n in zip(specs, names, strict=True) if n is not None]
        raise ValueError(
            f"no trained {', '.join(missing)} model for {cultivar} (its own or the "
            "all-cultivar one): "
            + (f"--models {' '.join(have)} uses the others, " if have else "")
            + "--retrain trains them"
        )
    return [n for n in names if n is not None]
