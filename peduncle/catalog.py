"""What a storage root holds, for people and scripts: its models (`models`), its trips and how far
each step got for them (`trips`), and SQL over its datasets (`sql`). Read only; plain data out.

A step's state for a trip is ``n/a`` for the metrics and report of a trip with no recording in
the evaluated split (training data), else ``done`` (its output is there and would not change if the steps up
to it were rerun now), ``stale`` (there, but a rerun would change it: a newer model version,
another build configuration, or a step before it that is stale) or ``missing``. Build and
detection are judged with the functions the steps themselves use (`build.frame_parts`,
`build.part_hash`, `detect.plan_detect`); metrics by the model versions and detections (their
detect hashes) they were scored from and their pose errors and ground truth still being stored;
reports by the model versions and the digest of the metrics rows they show.
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from datetime import UTC
from typing import Any

import pyarrow.compute as pc

from . import artefacts, detectors
from .build import build_hash, built_without_rois, frame_parts, part_hash
from .config import PipelineConfig
from .datasets import (
    ALL,
    DETECTIONS,
    FRAMES,
    GROUND_TRUTH,
    METRICS,
    POINTS,
    POSE_ERRORS,
    ROIS,
    SPLITS,
)
from .detect import DetectError, plan_detect
from .evaluation import MEASURED_COLUMNS, evaluation_hash, metrics_key
from .hashing import rows_sha256
from .pepper_model import PEPPER_MODEL, fruit_labels_changed
from .schema import load_schema
from .storage import Storage, check_name, partition_filter
from .training_data import data_changed

DONE, STALE, MISSING = "done", "stale", "missing"
NOT_APPLICABLE = "n/a"  # metrics and report of a trip with no recording in the evaluated split
SQL_EXTRA = "pip install 'peduncle[sql]'"


class CatalogError(ValueError):
    """A question the storage root cannot answer: an unknown model or trip, a bad query."""


class NothingStored(CatalogError):
    """The storage root holds nothing to ask about (no datasets to query)."""


# ------------------------------------------------------------------------------------ models


@dataclass
class ModelVersion:
    """One stored version of a model: what it was trained on and how it did on validation."""

    version: str
    latest: bool
    kind: str | None
    created: str | None  # when it was trained (else when its manifest was written), UTC
    trained_on: dict[str, Any]  # cultivar, seed, frames, trips, splits, epochs: what it holds
    validation: dict[str, Any]  # thresholds, F1, AP on validation (held out, for the pepper)
    path: str
    # recordings it learnt from whose rows have changed since (`training_data.data_changed`)
    data_changed: list[str] = field(default_factory=list)


@dataclass
class ModelInfo:
    name: str
    kind: str | None
    latest: str | None  # the version LATEST points at
    versions: list[ModelVersion] = field(default_factory=list)
    # what hides a version or LATEST (a dangling or malformed LATEST, a damaged manifest)
    problems: list[str] = field(default_factory=list)


def _lengths(facts: dict) -> dict:
    """A split's facts with lists (recordings) as their lengths."""
    return {k: len(v) if isinstance(v, list) else v for k, v in facts.items()}


def trained_on(manifest: dict) -> dict[str, Any]:
    """What a manifest says the model was trained on (keys it lacks are left out)."""
    frames = manifest.get("train_frames") or {}
    pepper = manifest.get("trained_on") or {}  # the pepper model's own section
    facts = {
        "cultivar": manifest.get("cultivar"),
        "seed": manifest.get("seed"),
        "epochs": (manifest.get("training") or {}).get("epochs"),
        "frames": {k: frames[k] for k in ("requested", "used", "available") if k in frames}
        or ({"used": pepper["frames"]} if "frames" in pepper else None),
        "trips": sorted({f[1] for f in frames.get("frames", [])}) or None,
        "splits": {s: _lengths(v) for s, v in (manifest.get("split") or {}).items()} or None,
        "pixels": pepper.get("pixels"),
        "recordings": len(pepper["frames_parts"]) if "frames_parts" in pepper else None,
        "fruit_labels": pepper.get("fruit_labels"),
    }
    return {k: v for k, v in facts.items() if v is not None}


def validation_figures(manifest: dict) -> dict[str, Any]:
    """A manifest's validation figures: its own section's numbers (thresholds, F1, AP, ...),
    or the pepper model's threshold and held-out figures."""
    figures = {
        k: v
        for k, v in (manifest.get("validation") or {}).items()
        if v is None or isinstance(v, int | float)
    }
    if "held_out" in manifest:
        figures.update({f"held_out_{k}": v for k, v in manifest["held_out"].items()})
        figures["threshold"] = manifest.get("threshold")
    return figures


def _created(storage: Storage, path: str, manifest: dict) -> str | None:
    if manifest.get("trained_at"):
        return str(manifest["trained_at"])
    for info in storage.list_dir(path):
        if info.base_name == artefacts.MANIFEST and info.mtime is not None:
            return info.mtime.astimezone(UTC).isoformat(timespec="seconds")
    return None


def _folders(storage: Storage, path: str) -> list[str]:
    return [
        i.base_name
        for i in storage.list_dir(path)
        if i.type.name == "Directory" and not i.base_name.startswith(".")
    ]


def latest_version(storage: Storage, name: str) -> str | None:
    path = artefacts.resolve(storage, name)
    return None if path is None else path.rsplit("/", 1)[-1]


def _latest(storage: Storage, name: str, versions: list[str]) -> tuple[str | None, str | None]:
    """The version `name`'s LATEST points at, and what is wrong with it (None when it is fine
    or absent): a pointer to a folder that is gone, or one that names no version at all."""
    pointer = storage.models_path(name, artefacts.LATEST)
    try:
        text = storage.read_bytes(pointer).decode().strip()
    except OSError:
        return None, None  # no LATEST (a model being written for the first time)
    except UnicodeDecodeError:
        text = None
    try:
        check_name("model version", text or "")
    except ValueError:
        return None, (
            f"{name}: {storage.location(pointer)} names no version ({text!r}): train it "
            "again, or write a stored version into it"
        )
    if text not in versions:
        return None, (
            f"{name}: {storage.location(pointer)} names {text}, which is not stored (dangling): "
            f"{name} has no latest version; train it again, or write a stored version into it"
        )
    return text, None


def models(storage: Storage, name: str | None = None) -> list[ModelInfo]:
    """Every stored model (or only `name`), its versions oldest first; CatalogError for an
    unknown `name`. A dangling LATEST or a damaged manifest hides only what it names: they
    are said in the model's `problems`."""
    names = _folders(storage, storage.models_path())
    if name is not None:
        if name not in names:
            raise CatalogError(
                f"no model {name!r} in {storage.location(storage.models_path())} "
                f"(models: {', '.join(names) or 'none'})"
            )
        names = [name]
    out = []
    for n in names:
        folders = _folders(storage, storage.models_path(n))
        stored = [v for v in folders if artefacts.resolve(storage, n, v) is not None]
        latest, problem = _latest(storage, n, stored)
        info = ModelInfo(n, None, latest, problems=[problem] if problem else [])
        for v in stored:  # a folder without a manifest: a version being written, or a leftover
            path = storage.models_path(n, v)
            try:
                manifest = artefacts.read_manifest(storage, path)
                if not isinstance(manifest, dict):
                    raise ValueError("not a JSON object")
                damaged = artefacts.damaged_files(storage, path, manifest)
            except ValueError as exc:
                info.problems.append(
                    f"{n}@{v}: its manifest {storage.location(f'{path}/{artefacts.MANIFEST}')} "
                    f"is damaged {str(exc).rpartition('unreadable manifest ')[2]}: the "
                    "version cannot be loaded; train it again or delete its folder"
                )
                continue
            if damaged:  # listed, as it is stored; loading it fails naming the same files
                info.problems.append(
                    f"{n}@{v} ({storage.location(path)}): {'; '.join(damaged)}: the version "
                    "cannot be loaded; train it again"
                )
            kind = manifest.get("kind") or ("pepper" if n == PEPPER_MODEL else None)
            info.versions.append(
                ModelVersion(
                    v,
                    v == latest,
                    kind,
                    _created(storage, path, manifest),
                    trained_on(manifest),
                    validation_figures(manifest),
                    storage.location(path),
                    fruit_labels_changed(storage, manifest)
                    if kind == "pepper"
                    else data_changed(storage, manifest),
                )
            )
        if not (info.versions or info.problems):
            continue
        info.versions.sort(key=lambda m: (m.created or "", m.version))
        info.kind = next(
            (m.kind for m in info.versions if m.latest),
            info.versions[-1].kind if info.versions else None,
        )
        out.append(info)
    return out


def detector_names(storage: Storage) -> list[str]:
    """The stored models that are detectors (``<kind>-<cultivar>[-<N>f]``), not the pepper's."""
    out = []
    for n in _folders(storage, storage.models_path()):
        try:
            detectors.ModelName.parse(n)
        except ValueError:
            continue
        out.append(n)
    return out


# ------------------------------------------------------------------------------------- trips


@dataclass
class TripInfo:
    """A trip: what was recorded, its split, and each step's state (`DONE`, `STALE`, `MISSING`)."""

    trip: str
    cultivars: list[str]
    sites: list[str]
    recordings: int
    frames: dict[str, int]  # total, labelled, unlabelled
    splits: dict[str, int]  # split -> recordings
    build: dict[str, Any]  # state, parts, up_to_date, stale, missing, features
    models: dict[str, dict[str, dict[str, Any]]]  # model -> detections / metrics / report


def _read(storage: Storage, name: str, columns: list[str] | None, trip: str | None) -> list[dict]:
    return storage.read(name, columns=columns, filter=partition_filter(None, trip)).to_pylist()


def _frames(storage: Storage, trip: str | None) -> dict[str, dict]:
    """Per trip: cultivars, sites, recordings, frames, labelled frames (labels read in Arrow,
    never as Python bytes)."""
    cols = ["cultivar", "trip", "site", "recording_sha256", "recording"]
    t = storage.read(FRAMES, columns=[*cols, "labels"], filter=partition_filter(None, trip))
    labelled = pc.is_valid(t.column("labels")).to_pylist()
    out: dict[str, dict] = defaultdict(_no_frames)
    for r, lab in zip(t.select(cols).to_pylist(), labelled, strict=True):
        f = out[r["trip"]]
        f["cultivars"].add(r["cultivar"])
        f["sites"] |= {r["site"]} - {None}
        f["recordings"].add(r["recording_sha256"])
        f["names"][r["recording_sha256"]] = r["recording"]
        f["n"] += 1
        f["labelled"] += lab
    return dict(out)


def _no_frames() -> dict:
    return {
        "cultivars": set(),
        "sites": set(),
        "recordings": set(),
        "names": {},  # recording_sha256 -> the name its frames are stored under
        "n": 0,
        "labelled": 0,
    }


def build_states(storage: Storage, cfg: PipelineConfig, trip: str | None) -> dict[str, dict]:
    """Per trip: how many of its recordings' rois/points parts carry the build hash the build
    step would give them now (with or without features: `--no-features`), as `plan_build`
    decides, without its side effects (splits, training a pepper model)."""
    parts = frame_parts(storage, trip=trip)
    pepper = latest_version(storage, PEPPER_MODEL)
    hashes = {wf: build_hash(cfg, pepper, wf) for wf in (True, False)} if pepper else {}
    cols = ["recording_sha256", "build_hash", "trip"]
    rows = {ROIS: _read(storage, ROIS, [*cols, "pepper_points"], trip)}
    rows[POINTS] = _read(storage, POINTS, cols, trip)
    stored = {name: {r["recording_sha256"]: r["build_hash"] for r in rows[name]} for name in rows}
    # a RoI with depth has a points row: its points part lost, the recording is not built (as
    # `plan_build` judges it; once "done", and the next detect failed: sweep 16, M2)
    with_points = {r["recording_sha256"] for r in rows[ROIS] if r["pepper_points"] is not None}
    for sha, h in built_without_rois(storage, parts).items():  # built: no RoI found
        stored[ROIS].setdefault(sha, h)
    out: dict[str, dict] = {}
    # parts of recordings whose frames are gone from the trip (bytes replaced, removed, moved to
    # another trip: a retired trip's once read "build done"): the next build removes them
    frames = storage.read(FRAMES, columns=["recording_sha256", "trip"]).to_pylist()
    live = {(r["recording_sha256"], r["trip"]) for r in frames}
    for name in (ROIS, POINTS):
        for r in rows[name]:
            if (r["recording_sha256"], r["trip"]) not in live:
                out.setdefault(r["trip"], _no_parts())["gone"].add(r["recording_sha256"])
    for p in parts:
        s = out.setdefault(p["trip"], _no_parts())
        s["parts"] += 1
        key = p["recording_sha256"]
        if key not in stored[ROIS] or (key in with_points and key not in stored[POINTS]):
            s["missing"] += 1
            continue
        for wf, bh in hashes.items():
            want = part_hash(bh, p)
            if stored[ROIS][key] == want and stored[POINTS].get(key, want) == want:
                s["up_to_date"] += 1
                s.setdefault("features", set()).add(wf)
                break
        else:
            s["stale"] += 1
    for s in out.values():
        features = s.pop("features", set())
        s["features"] = None if len(features) != 1 else features.pop()
        s["left_behind"] = len(s.pop("gone"))
        s["state"] = (
            STALE
            if s["left_behind"]
            else DONE
            if s["up_to_date"] == s["parts"]
            else MISSING
            if s["missing"] == s["parts"]
            else STALE
        )
    return out


def stale_build_notes(
    storage: Storage, cfg: PipelineConfig, trip: str | None, what: str = "these figures are"
) -> dict[str, str]:
    """trip (`trip`, or every one) -> why its RoIs do not describe its frames and this
    configuration as they are now (labels corrected and re-ingested, points built with other
    settings, frames moved away, without a build since), for each trip whose build
    `build_states` judges stale. `what`: whose RoIs they are (evaluate's figures, detect's
    scores). Once unsaid by evaluate (labels corrected: sweep 9; frames gone: sweep 14, V7) and
    by detect (other feature settings: sweep 15, W2)."""
    out = {}
    for t, state in build_states(storage, cfg, trip).items():
        if state["state"] == STALE and (note := _stale_build(t, state, what)):
            out[t] = note
    return out


def _stale_build(trip: str, state: dict, what: str) -> str | None:
    why = []
    if state["stale"]:
        why.append(
            f"{state['stale']} recording(s) of {state['parts']} changed since their RoIs were "
            "built, or were built with other settings than this configuration's (labels "
            "corrected, features.*, roi.*)"
        )
    if state.get("left_behind"):
        why.append(
            f"RoIs of {state['left_behind']} recording(s) whose frames are gone (moved to "
            "another trip, or replaced)"
        )
    if state.get("missing"):  # ingested, never built: once left out of training unsaid (F1)
        why.append(f"{state['missing']} recording(s) ingested since and not built yet")
    if not why:
        return None
    return (
        f"trip {trip}: its build is stale ({'; '.join(why)}): {what} of the RoIs and points as "
        "they were built; run build first"
    )


def _no_parts() -> dict:
    return {"parts": 0, "up_to_date": 0, "stale": 0, "missing": 0, "gone": set()}


def _to_detect(
    storage: Storage, cfg: PipelineConfig, names: list[str], quick: bool
) -> dict[str, set[str] | str]:
    """Per stored model: the recordings `plan_detect` would (re)detect with its LATEST version,
    or why it cannot tell (the model does not load). Nothing under `quick` (no model loaded)."""
    if quick:
        return {}
    out: dict[str, set[str] | str] = {}
    built: set[str] | None = None  # the cultivars with RoIs, read when a cultivar model asks
    for name in names:
        cultivar = detectors.model_cultivar(
            name
        )  # a cultivar model detects its cultivar's recordings only
        if cultivar is not None:
            if built is None:
                built = set(storage.read(ROIS, columns=["cultivar"]).column("cultivar").to_pylist())
            if built and cultivar not in built:  # none of its cultivar: nothing it would detect
                out[name] = set()
                continue
        try:
            plan = plan_detect(storage, name, cfg, cultivar=cultivar, warn=False)
            out[name] = {p["recording_sha256"] for p in plan.todo}
        except DetectError as exc:
            out[name] = str(exc)  # no RoIs, or a model that does not load
    return out


def _needs_depth(name: str) -> bool:
    try:
        return detectors.get(detectors.ModelName.parse(name).kind).needs_depth
    except (ValueError, KeyError, LookupError):
        return False


def _versions(rows: list[dict]) -> list[str]:
    return sorted({r["model_version"] for r in rows})


def _detections_state(
    rows: list[dict],
    roi_parts: set[str],
    latest: str | None,
    todo: set[str] | str | None,
    kept: list[str] = (),
) -> dict[str, Any]:
    """One trip's detections of one model against its LATEST version (`kept`: those of their
    versions still stored, where there is no LATEST)."""
    versions = _versions(rows)
    out: dict[str, Any] = {"versions": versions, "latest": latest}
    if not rows:
        return {**out, "state": MISSING}
    if latest is None and kept:  # LATEST gone or dangling: the version is there, unpointed
        return {
            **out,
            "made_with": "no latest",
            "state": STALE,
            "detail": f"the model has no latest version (its LATEST is missing or names no "
            f"stored version: see `peduncle models`); {', '.join(kept)}, which made these "
            "detections, is still stored",
        }
    if latest is None:  # not "older": there is no version to detect with
        return {
            **out,
            "made_with": "deleted",
            "state": STALE,
            "detail": "the model is no longer stored",
        }
    out["made_with"] = (
        "latest" if versions == [latest] else "older" if latest not in versions else "mixed"
    )
    done = {r["recording_sha256"] for r in rows}
    if isinstance(todo, str):
        return {**out, "state": STALE, "detail": todo}
    if isinstance(todo, set):  # exact: what detect would redo
        redo = len(roi_parts & todo)
    else:  # quick: coverage and versions only
        older = {r["recording_sha256"] for r in rows if r["model_version"] != latest}
        redo = len((roi_parts - done) | (older & roi_parts))
    out["recordings"] = len(done)
    if redo:
        out["detail"] = f"{redo} of {len(roi_parts)} recordings to (re)detect"
    return {**out, "state": STALE if redo else DONE}


def _scored_inputs_gone(
    storage: Storage,
    trip: str,
    model: str,
    split: str,
    scored: list[dict],
    detect_hashes: set[str],
    truth: set[tuple[str, int]],
) -> str | None:
    """Why metrics rows `scored` are not of the inputs stored now though made with the same
    model version (None when they are): the detections were made again since (another filter or
    pose config, rebuilt RoIs: other detect hashes), or the pose errors or the ground truth they
    were scored with are gone. Versions alone once called them done (sweep 16, X1, X2)."""
    if detect_hashes != {h for r in scored for h in r["detect_hashes"] or []}:
        return "scored from other detections than those stored now: detected again since"
    errors = storage.read_key(
        POSE_ERRORS, metrics_key(trip, model, split), ["recording", "stamp_ns"]
    )
    targets = max(r["truth_targets"] for r in scored)  # the row of every cultivar's
    if errors.num_rows != targets:
        return f"{errors.num_rows} of their {targets} pose error rows are stored"
    gone = {(r["recording"], r["stamp_ns"]) for r in errors.to_pylist()} - truth
    if gone:
        return (
            f"the ground truth of {len(gone)} frame(s) they were scored against is gone: "
            "store it again with evaluate --ground-truth"
        )
    return None


def _follow(before: dict, versions: list[str]) -> dict[str, Any]:
    """A step computed from the one `before` (metrics from detections, the report from
    metrics): missing without output, done when it was made from the same versions and the step
    before is done, else stale."""
    if not versions:
        return {"state": MISSING, "versions": []}
    same = before["state"] != MISSING and versions == before.get("versions")
    state = DONE if same and before["state"] == DONE else STALE
    return {"state": state, "versions": versions}


def _report_versions(storage: Storage, trip: str) -> tuple[dict[str, list[str]], str | None]:
    """Model -> versions the trip's ``summary.json`` reports on ({} without a report; a report
    of an unlabelled trip names no version: its models map to ["?"]), and the digest of the
    metrics rows it was made from (None where it has none)."""
    try:
        summary = json.loads(storage.read_bytes(storage.report_path(trip, "summary.json")))
    except (OSError, ValueError):
        return {}, None
    out: dict[str, set[str]] = defaultdict(set)
    for c in (summary.get("cultivars") or {}).values():
        for model, facts in (c.get("models") or {}).items():
            out[model].add(str(facts.get("model_version") or "?"))
    return {m: sorted(v) for m, v in out.items()}, summary.get("metrics_sha256")


def trips(
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    trip: str | None = None,
    quick: bool = False,
) -> list[TripInfo]:
    """Every trip of the storage root (or only `trip`; CatalogError when it has none of it),
    sorted by name. `quick`: judge detections by model version and coverage only, without
    loading the models (`_to_detect`), so a changed filter or pose config is not seen."""
    frames = _frames(storage, trip)
    rois = _read(
        storage, ROIS, ["trip", "cultivar", "recording_sha256", "pepper_points", "split"], trip
    )
    dets = _read(
        storage,
        DETECTIONS,
        ["trip", "model", "model_version", "recording_sha256", "split", "detect_hash"],
        trip,
    )
    split = cfg.evaluation.split
    mets = [r for r in _read(storage, METRICS, None, trip) if r["split"] == split]
    names = set(frames) | {r["trip"] for r in rois + dets + mets}
    if trip is not None and trip not in names:
        known = sorted(set(storage.read(FRAMES, columns=["trip"]).column("trip").to_pylist()))
        raise CatalogError(
            f"no trip {trip!r} in {storage.root} (trips: {', '.join(known) or 'none'})"
        )
    builds = build_states(storage, cfg, trip)
    splits: dict[str, Counter] = defaultdict(Counter)
    by_bytes: dict[tuple[str, str], str] = {}  # (trip, recording_sha256) -> split
    for r in _read(storage, SPLITS, ["trip", "recording", "split", "recording_sha256"], trip):
        # a recording's row stays where it was assigned when it moves (it keeps its split
        # wherever it goes): counted in the trip that holds it, once (a renamed recording
        # has its old name's row too: counted twice, sweep 14, V2), its name's row first
        sha = r["recording_sha256"]  # None in rows of schema v1
        if sha is None:
            splits[r["trip"]][r["split"]] += 1
            continue
        held = frames.get(r["trip"], _no_frames())["names"]
        if sha in held and ((r["trip"], sha) not in by_bytes or held[sha] == r["recording"]):
            by_bytes[r["trip"], sha] = r["split"]
    for r in rois:  # no splits row (its part lost): the split build restores from these rows
        if r["recording_sha256"] in frames.get(r["trip"], _no_frames())["recordings"]:
            by_bytes.setdefault((r["trip"], r["recording_sha256"]), r["split"])
    for (t, _), s in by_bytes.items():
        splits[t][s] += 1
    stored = detector_names(storage)
    latest = {n: latest_version(storage, n) for n in stored}
    todo = _to_detect(storage, cfg, [n for n in stored if latest[n]], quick)
    evaluation_now = evaluation_hash(cfg)
    truth = defaultdict(set)  # trip -> its frames with ground truth
    for r in _read(storage, GROUND_TRUTH, ["trip", "recording", "stamp_ns"], trip):
        truth[r["trip"]].add((r["recording"], r["stamp_ns"]))
    out = []
    for t in sorted(names):
        f = frames.get(t) or _no_frames()
        trip_rois = [r for r in rois if r["trip"] == t]
        mine = [d for d in dets if d["trip"] == t]
        reported, reported_rows = _report_versions(storage, t)
        rows_now = rows_sha256([r for r in mets if r["trip"] == t], MEASURED_COLUMNS)
        build = builds.get(t, {"state": MISSING, "parts": 0})
        steps = {}
        for m in sorted(set(stored) | {d["model"] for d in mine + mets if d["trip"] == t}):
            # a model of 3D points has nothing to score in a recording without depth (detect
            # passes over it): once such a trip's steps were stale for good
            points_only = _needs_depth(m)
            rows = [d for d in mine if d["model"] == m]
            cultivar = detectors.model_cultivar(
                m
            )  # a cultivar model: only that cultivar's recordings
            own = [r for r in trip_rois if cultivar in (None, r["cultivar"])]
            roi_parts = {r["recording_sha256"] for r in own}
            depth_parts = {r["recording_sha256"] for r in own if r["pepper_points"] is not None}
            why = None
            if cultivar is not None and trip_rois and not own and not rows:
                # detect passes over the trip: once "missing" for good
                why = f"no {cultivar} recording: {m} scores {cultivar}'s"
            elif points_only and roi_parts and not depth_parts and not rows:
                why = f"no recording with depth: {m} scores 3D points"
            if why:
                na = {"state": NOT_APPLICABLE, "versions": [], "detail": why}
                steps[m] = {"detections": na, "metrics": na, "report": na}
                continue
            kept = []
            if latest.get(m) is None:
                kept = [v for v in _versions(rows) if artefacts.resolve(storage, m, v)]
            detections = _detections_state(
                rows, depth_parts if points_only else roi_parts, latest.get(m), todo.get(m), kept
            )
            if detections["state"] == DONE and build["state"] != DONE:  # its RoIs will change
                detections.update(state=STALE, detail=f"the build is {build['state']}")
            scored = [r for r in mets if (r["trip"], r["model"]) == (t, m)]
            metrics = _follow(detections, _versions(scored))
            if metrics["state"] == DONE and any(
                r.get("evaluation_hash") not in (None, evaluation_now) for r in scored
            ):
                metrics.update(state=STALE, detail="scored with other evaluation settings")
            if metrics["state"] == DONE:  # what evaluate scored: its split, the trip's bytes
                hashes = {
                    d["detect_hash"]
                    for d in rows
                    if split in ("all", d["split"]) and d["recording_sha256"] in f["recordings"]
                }
                why = _scored_inputs_gone(storage, t, m, split, scored, hashes, truth[t])
                if why:
                    metrics.update(state=STALE, detail=why)
            report = _follow(metrics, reported.get(m, []))
            if report["state"] == DONE and reported_rows not in (None, rows_now):
                report.update(state=STALE, detail="its figures changed since the report")
            if "?" in report["versions"] and metrics["state"] != MISSING:  # unlabelled: no version
                report["state"] = metrics["state"]
            if split != "all" and not splits[t][split] and metrics["state"] == MISSING:
                why = f"no {split}-split recordings: the trip is training data"
                metrics = {"state": NOT_APPLICABLE, "versions": [], "detail": why}
                report = {**metrics, "versions": report["versions"]}
            steps[m] = {"detections": detections, "metrics": metrics, "report": report}
        out.append(
            TripInfo(
                t,
                sorted(f["cultivars"]),
                sorted(f["sites"]),
                len(f["recordings"]),
                {"total": f["n"], "labelled": f["labelled"], "unlabelled": f["n"] - f["labelled"]},
                dict(sorted(splits[t].items())),
                build,
                steps,
            )
        )
    return out


# --------------------------------------------------------------------------------------- sql


def dataset_views(storage: Storage) -> dict[str, str]:
    """The DuckDB view of every dataset that has parts: name -> its query. Hive partitioned,
    the partition columns typed VARCHAR (so parts written before they were stored in the files
    read as strings too) and first, as `Storage.read` gives them; the files' columns united by
    name (a part written before a schema version added a column reads it as NULL)."""
    views = {}
    for name in ALL:
        files = storage.part_files(name)  # not a glob: a stray copy would be read as data
        if not files:
            continue
        parts = load_schema(name).partitioning
        # real paths: DuckDB's sandbox below allows folders by their real path, so a dataset
        # folder that is a symlink (moved to another disk) once failed as a permission error
        listed = ", ".join("'" + os.path.realpath(f).replace("'", "''") + "'" for f in files)
        options = ["union_by_name=true", f"hive_partitioning={str(bool(parts)).lower()}"]
        columns = "*"
        if parts:
            types = ", ".join(f"'{p}': 'VARCHAR'" for p in parts)
            options.append(f"hive_types={{{types}}}")
            columns = f"{', '.join(parts)}, * EXCLUDE ({', '.join(parts)})"
        views[name] = f"SELECT {columns} FROM read_parquet([{listed}], {', '.join(options)})"
    return views


@dataclass
class SqlResult:
    columns: list[str]
    rows: list[tuple]
    unread: dict[str, str] = field(default_factory=dict)  # dataset -> why it has no view


# EXPLAIN's own words before the statement it explains (its options in parentheses)
_EXPLAIN = re.compile(
    r"\s*(?:(?:--[^\n]*\n|/\*.*?\*/)\s*)*explain\b\s*(?:analyze\b\s*)?(?:\([^)]*\)\s*)?",
    re.IGNORECASE | re.DOTALL,
)


def read_only(duckdb: Any, query: str) -> None:
    """CatalogError unless every statement of `query` only reads: a SELECT (DESCRIBE, SHOW,
    SUMMARIZE and VALUES are SELECTs to DuckDB), or EXPLAIN (ANALYZE) of one. The sandbox alone
    does not do: the datasets' folders it must allow reading are writable to COPY ... TO.
    duckdb.Error when `query` does not parse."""
    statements = duckdb.extract_statements(query)
    if not statements:  # "", ";" or only a comment
        raise CatalogError(f"the query {query!r} holds no SQL statement")
    select = duckdb.StatementType.SELECT
    for st in statements:
        what = st.type.name
        if st.type == duckdb.StatementType.EXPLAIN:  # EXPLAIN ANALYZE runs what it explains
            m = _EXPLAIN.match(st.query)
            inner = duckdb.extract_statements(st.query[m.end() :]) if m else []
            what = "EXPLAIN of " + (inner[0].type.name if len(inner) == 1 else "this")
            ok = len(inner) == 1 and inner[0].type == select
        else:
            ok = st.type == select
        if not ok:
            raise CatalogError(
                f"peduncle sql only reads (SELECT, or EXPLAIN of one), it does not run "
                f"{what}: {' '.join(st.query.split())[:80]!r} (the datasets are written "
                "by peduncle's commands only)"
            )


def sql(storage: Storage, query: str) -> SqlResult:
    """Run `query` with DuckDB (embedded, in memory) over the datasets, each a view named after
    it. Only the datasets' folder can be read; nothing can be written: only read-only
    statements run (`read_only`), and DuckDB's external access is off after the views are made.
    CatalogError for a URL root, a root with no datasets (`NothingStored`), a statement that is
    no SELECT or a failing query; ImportError (naming the extra) without DuckDB."""
    if not storage.local:
        raise CatalogError(
            f"peduncle sql reads a local storage root only, not {storage.root} (DuckDB would "
            "need its httpfs extension, which is not installed): copy the datasets to a local "
            "folder, or query them with DuckDB and httpfs yourself"
        )
    try:
        import duckdb
    except ImportError as exc:
        raise ImportError(f"peduncle sql needs DuckDB: {SQL_EXTRA}") from exc
    views = dataset_views(storage)
    if not views:
        raise NothingStored(f"no datasets in {storage.root} to query")
    con = duckdb.connect(":memory:")
    try:
        unread = {}  # a damaged part leaves its dataset without a view, not every query
        for name, source in views.items():
            try:  # binding reads every part's footer: a damaged one fails here
                con.execute(f'CREATE VIEW "{name}" AS {source}')
            except duckdb.Error as exc:
                unread[name] = str(storage.diagnose(name, exc))
        made = [n for n in views if n not in unread]
        folders = {os.path.realpath(storage.dataset_path(n)) for n in views}
        allowed = ", ".join("'" + f.replace("'", "''") + "/'" for f in sorted(folders))
        con.execute(f"SET allowed_directories=[{allowed}]")
        con.execute("SET enable_external_access=false")
        try:
            read_only(duckdb, query)
            cur = con.execute(query)
        except duckdb.Error as exc:
            raise CatalogError(
                f"{exc} (views: {', '.join(made)})"
                + "".join(f"; no view {n}: {why}" for n, why in unread.items())
            ) from exc
        if cur is None:  # "", ";" or only a comment: DuckDB runs nothing and returns None
            raise CatalogError(f"the query {query!r} holds no SQL statement")
        if cur.description is None:  # a statement without a result
            return SqlResult([], [], unread)
        return SqlResult([d[0] for d in cur.description], cur.fetchall(), unread)
    finally:
        con.close()
