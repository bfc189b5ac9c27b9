"""The comparative study as one command (`peduncle study`): MiniInception, PFH-SVM and the
colour-only baseline over a learning curve of training-set sizes and seeds, choices made on a
development trip, a fresh-seed test trip touched once, and a report (study.html, study.json,
study.csv).

`run_study` runs the protocol in this order, and the order is the protocol:

1. **data**: a simulated training trip, large enough for the largest size (its recordings split
   into train / validation / test as any trip's are, `peduncle.splits`), and a development trip
   with a fresh seed whose recordings are all held out (split ``test``); each simulated,
   ingested and built the way the field-trip flow does it, and only where the storage lacks it;
2. **train** every (kind, size, seed): the train step, operating thresholds chosen on the
   validation split; a stored version trained on the same inputs is reused;
3. **develop**: every model detected and evaluated on the development trip;
4. **choose**, from the development trip's figures only: per kind, the training-set size and
   seed to deploy (`choose`);
5. **test** (`final_test`, which needs the choices): only now is the test trip (another fresh
   seed) simulated, ingested and built, and every model detected and evaluated on it, once;
6. **report**: learning curves with 95% bootstrap intervals over the test frames and the spread
   over seeds, paired comparisons, the published figures beside ours.

Detections and metrics are keyed by model *name*, and a name's seeds are versions of it, so a
seed's detections replace the previous seed's: each (trip, version) is detected and evaluated in
turn, and what the figures need is kept in a cache under the report area
(``reports/study/cache/<trip>/<name>@<version>.json.zlib``), keyed by everything it depends on, so
a rerun reuses it.

Plain functions over the `peduncle` steps (no Prefect). The steps (build, train, detect,
evaluation, the simulator, matplotlib) are imported where they are used: the command line's
parser reads `StudyConfig`'s defaults from this module.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import tempfile
import time
import zlib
from collections import Counter
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from . import artefacts, detectors, package_version
from .config import PipelineConfig, SplitConfig
from .datasets import DETECTIONS, FRAMES, POSE_ERRORS, ROIS, SPLITS
from .detectors import ALL_CULTIVARS, display_name
from .hashing import sha256_json
from .method import PUBLISHED
from .splits import TEST, TRAIN, VALIDATION, assign_splits
from .storage import Storage, atomic_file, check_partition_value
from .training_data import (
    TrainError,
    TrainProgress,
    TrainRequest,
    annotated_rois,
    frame_key,
    frames_facts,
    select_frames,
)

log = logging.getLogger(__name__)

KINDS = ("miniinception", "pfh-svm", "colour-only")  # the study's two and the baseline
FIGURES = ("f1_raw", "f1_filtered", "cut_success")  # at the thresholds chosen on validation
CHOICE_FIGURES = FIGURES
REPORT_AREA = "study"  # reports/study/ unless --out says otherwise
# what the cache keeps of a detections row: everything but the per-point and per-pixel arrays
# (whatever else `evaluation.estimates` reads, now or later, is kept; pose-error rows whole)
BULKY_DETECTION_COLUMNS = {"point_scores", "point_stage", "pixel_scores", "config"}
CACHE_VERSION = 2  # 2: pose-error rows whole (a missed target's labelled peduncle pixels)
METRIC_COLUMNS = (
    "frames",
    "fruit_seen",
    "targets",
    "peduncles_found",
    "truth_targets",
    "operating_threshold",
    "filtered_operating_threshold",
    "raw_best_f1",
    "filtered_best_f1",
    "raw_f1_at_operating",
    "filtered_f1_at_operating",
    "raw_ap",
    "filtered_ap",
    "pose_cut_success_rate",
    "heuristic_cut_success_rate",
    "pose_centreline_error_mm_median",
    "pose_axis_error_deg_median",
    "points_per_s",
)


class StudyError(RuntimeError):
    """The study cannot go on (a step failed, the storage mixes in other training data, ...);
    the message says which step and why."""


# ------------------------------------------------------------------------------ configuration


def _date(name: str, value: str) -> None:
    try:
        datetime.strptime(value, "%Y-%m-%d")
    except ValueError:
        raise ValueError(f"study.{name} must be a date YYYY-MM-DD, got {value!r}") from None


@dataclass(frozen=True)
class StudyConfig:
    """What the study runs. The method's own parameters stay in `PipelineConfig`."""

    sizes: tuple[int, ...] = (20, 41, 74, 150, 300)  # training frames (41, 74: the paper's)
    seeds: tuple[int, ...] = (0, 1, 2)  # training seeds: frame selection and fit
    kinds: tuple[str, ...] = KINDS
    epochs: int | None = None  # MiniInception epochs; None: miniinception.epochs
    cultivars: tuple[str, ...] = ("ducati", "mercuno")
    sites: tuple[str, ...] = ("cleveland", "giru")  # taken in turn by the recordings
    # the three simulated trips: distinct names and simulator seeds (the test trip's is fresh)
    train_trip: str = "study-train"
    dev_trip: str = "study-dev"
    test_trip: str = "study-test"
    train_seed: int = 1001
    dev_seed: int = 2002
    test_seed: int = 3003
    train_date: str = "2026-03-02"
    dev_date: str = "2026-03-09"
    test_date: str = "2026-03-16"
    train_frames_per_recording: int = 10
    dev_frames: int = 48  # per trip, every cultivar together (rounded up to whole recordings)
    test_frames: int = 48
    trip_frames_per_recording: int = 6  # of the development and test trips
    # share of simulated frames expected to give an annotated RoI (the pepper detector misses
    # some fruit); sizes the training trip, which grows by a recording per cultivar if short
    frame_yield: float = 0.9
    max_growth: int = 4  # at most this many such extra recordings per cultivar
    # what the development trip chooses on: the robot's figure, after the filter
    choose_on: str = "f1_filtered"
    # per kind, the smallest size whose seed-mean development figure is within this of the
    # best (annotation costs; differences of 0.01 are noise on trips of this size)
    size_tolerance: float = 0.01
    compare: tuple[str, str] = ("miniinception", "pfh-svm")  # the paired comparison, A - B

    def __post_init__(self) -> None:
        for name in ("sizes", "seeds", "kinds", "cultivars", "sites", "compare"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if not self.sizes or any(int(n) != n or n < 1 for n in self.sizes):
            raise ValueError("study.sizes must be training-frame counts >= 1")
        if len(set(self.sizes)) != len(self.sizes):
            raise ValueError("study.sizes must not repeat")
        object.__setattr__(self, "sizes", tuple(sorted(int(n) for n in self.sizes)))
        if not self.seeds or any(int(s) != s or s < 0 for s in self.seeds):
            raise ValueError("study.seeds must be integers >= 0")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError("study.seeds must not repeat")
        if not self.kinds:
            raise ValueError("study.kinds must name at least one detector")
        object.__setattr__(self, "kinds", tuple(detectors.get(k).kind for k in self.kinds))
        if len(set(self.kinds)) != len(self.kinds):
            raise ValueError("study.kinds must not repeat")
        if self.epochs is not None and self.epochs < 1:
            raise ValueError("study.epochs must be >= 1")
        if not self.cultivars or not self.sites:
            raise ValueError("study.cultivars and study.sites must not be empty")
        trips = (self.train_trip, self.dev_trip, self.test_trip)
        for t in trips:
            check_partition_value("trip", t)
        if len(set(trips)) != 3:
            raise ValueError("study: the training, development and test trips need distinct names")
        if len({self.train_seed, self.dev_seed, self.test_seed}) != 3:
            raise ValueError("study: each trip needs a fresh simulator seed (all three distinct)")
        for name in ("train_date", "dev_date", "test_date"):
            _date(name, getattr(self, name))
        for name in (
            "train_frames_per_recording",
            "dev_frames",
            "test_frames",
            "trip_frames_per_recording",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"study.{name} must be >= 1")
        if not 0 < self.frame_yield <= 1:
            raise ValueError("study.frame_yield must be in (0, 1]")
        if self.max_growth < 0:
            raise ValueError("study.max_growth must be >= 0")
        if self.choose_on not in CHOICE_FIGURES:
            raise ValueError(f"study.choose_on must be one of {', '.join(CHOICE_FIGURES)}")
        if self.size_tolerance < 0:
            raise ValueError("study.size_tolerance must be >= 0")
        if len(self.compare) != 2 or self.compare[0] == self.compare[1]:
            raise ValueError("study.compare must name two different detector kinds")
        for k in self.compare:
            detectors.get(k)

    @classmethod
    def quick(cls, **changes: Any) -> StudyConfig:
        """A tiny run (minutes on two cores): two small sizes, one seed, two epochs, small
        trips under their own names (so they never mix with a full study's)."""
        tiny = {
            "sizes": (4, 8),
            "seeds": (0,),
            "epochs": 2,
            "train_trip": "quick-train",
            "dev_trip": "quick-dev",
            "test_trip": "quick-test",
            "train_frames_per_recording": 4,
            "dev_frames": 8,
            "test_frames": 8,
            "trip_frames_per_recording": 4,
        }
        return cls(**{**tiny, **changes})

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}


def study_pipeline(cfg: PipelineConfig) -> PipelineConfig:
    """The pipeline config the study runs with: the development and test trips are held out
    whole (split test), so evaluation reads the test split."""
    return replace(cfg, evaluation=replace(cfg.evaluation, split=TEST))


# ------------------------------------------------------------------------------ progress


def _rate(done: int, seconds: float, unit: str) -> str:
    per_s = done / max(seconds, 1e-9)
    return f"{per_s:.2f} {unit}/s" if per_s >= 1 else f"{60 * per_s:.2f} {unit}/min"


class StudyProgress:
    """What a study reports as it goes. `phase` starts a counted phase (frames simulated,
    models trained, models measured on a trip), `advance` counts one item of it, `log` says
    something; this default writes log lines with counts and rates (at most ~10 per phase)."""

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self.logger = logger or log
        self.phases: dict[str, dict[str, Any]] = {}

    def phase(self, name: str, total: int, unit: str) -> None:
        self.phases[name] = {"done": 0, "total": total, "unit": unit, "t0": time.perf_counter()}
        self.log(f"{name}: {total} {unit}")

    def advance(self, name: str, note: str = "") -> None:
        p = self.phases[name]
        p["done"] += 1
        step = max(1, p["total"] // 10)
        if note or p["done"] % step == 0 or p["done"] == p["total"]:
            rate = _rate(p["done"], time.perf_counter() - p["t0"], p["unit"])
            self.log(f"{name}: {p['done']}/{p['total']} ({rate}){' ' + note if note else ''}")

    def log(self, text: str) -> None:
        self.logger.info("%s", text)


class _TrainLog(TrainProgress):
    """A model's training as the study's log lines: one per epoch."""

    def __init__(self, progress: StudyProgress, label: str) -> None:
        self.progress, self.label = progress, label

    def epoch(self, log_: Any) -> None:  # an engine.EpochLog
        f1 = log_.validation.get("f1") if log_.validation else None
        self.progress.log(
            f"  {self.label} epoch {log_.epoch + 1}: loss {log_.train_loss:.4f}, validation F1 "
            f"{'-' if f1 is None else f'{f1:.3f}'}, {log_.seconds:.1f} s"
        )


# ------------------------------------------------------------------------------ the trips


@dataclass(frozen=True)
class TripPlan:
    """One simulated trip of the study: its role, name, seed and size; `split` forces every
    recording into one split (the held-out trips), None splits them as any trip."""

    role: str  # train | dev | test
    name: str
    seed: int
    date: str
    recordings: int  # per cultivar
    frames_per_recording: int
    split: str | None


def split_counts(n: int, split: SplitConfig) -> Counter:
    """How many of `n` recordings of one (cultivar, trip) go to each split (`assign_splits`:
    the counts depend on n only, not on the names)."""
    return Counter(assign_splits([f"r{i:05d}" for i in range(n)], {}, split).values())


def training_recordings(cfg: StudyConfig, split: SplitConfig) -> int:
    """Recordings per cultivar of a training trip with enough training frames for the largest
    size (whole recordings go to a split; at least one validation recording per cultivar, to
    choose the operating thresholds on)."""
    per_recording = cfg.train_frames_per_recording * len(cfg.cultivars) * cfg.frame_yield
    n = 3  # the first count with a validation recording
    while True:
        c = split_counts(n, split)
        if c[VALIDATION] >= 1 and c[TRAIN] * per_recording >= max(cfg.sizes):
            return n
        n += 1


def trip_plans(cfg: StudyConfig, split: SplitConfig) -> dict[str, TripPlan]:
    per = len(cfg.cultivars) * cfg.trip_frames_per_recording
    fpr = cfg.trip_frames_per_recording
    return {
        "train": TripPlan(
            "train",
            cfg.train_trip,
            cfg.train_seed,
            cfg.train_date,
            training_recordings(cfg, split),
            cfg.train_frames_per_recording,
            None,
        ),
        "dev": TripPlan(
            "dev", cfg.dev_trip, cfg.dev_seed, cfg.dev_date, -(-cfg.dev_frames // per), fpr, TEST
        ),
        "test": TripPlan(
            "test",
            cfg.test_trip,
            cfg.test_seed,
            cfg.test_date,
            -(-cfg.test_frames // per),
            fpr,
            TEST,
        ),
    }


def stored_recordings(storage: Storage, trip: str) -> set[str]:
    if not storage.keys(FRAMES):
        return set()
    t = storage.read(FRAMES, columns=["recording"], filter=pc.field("trip") == trip)
    return set(t.column(0).to_pylist())


def trip_facts(storage: Storage, plan: TripPlan) -> dict[str, Any]:
    """What a built trip holds: recordings per split, frames, frames with RoIs, RoIs."""
    where = pc.field("trip") == plan.name
    splits = storage.read(SPLITS, filter=where).to_pylist() if storage.keys(SPLITS) else []
    frames = storage.read(FRAMES, columns=["stamp_ns"], filter=where).num_rows
    rois = storage.read(ROIS, columns=["recording", "stamp_ns"], filter=where).to_pylist()
    return {
        "role": plan.role,
        "trip": plan.name,
        "simulator_seed": plan.seed,
        "date": plan.date,
        "recordings_per_cultivar": plan.recordings,
        "frames_per_recording": plan.frames_per_recording,
        "recordings": len(splits),
        "recordings_by_split": dict(sorted(Counter(r["split"] for r in splits).items())),
        "frames": frames,
        "frames_with_rois": len({(r["recording"], r["stamp_ns"]) for r in rois}),
        "rois": len(rois),
    }


def prepare_trip(
    storage: Storage,
    pcfg: PipelineConfig,
    cfg: StudyConfig,
    plan: TripPlan,
    inbox: Path,
    progress: StudyProgress,
    pepper_labels: bool = False,
) -> dict[str, Any]:
    """Simulate the trip's recordings the storage lacks into `inbox/<trip>/`, ingest them with
    their annotations and ground truth, build the trip (incremental), check its splits.
    `pepper_labels`: the trip's fruit labels may train the pepper model (the training trip's;
    the build trains one only when the storage has none)."""
    from . import evaluation
    from .build import BuildError, build
    from .ingest.recordings import IngestOptions, ingest_paths
    from .sim.trip import TripSpec, recording_stem, write_recording

    spec = TripSpec(
        cultivars=cfg.cultivars,
        sites=cfg.sites,
        recordings=plan.recordings,
        frames_per_recording=plan.frames_per_recording,
        seed=plan.seed,
        date=plan.date,
        trip=plan.name,
    )
    folder = inbox / plan.name
    have = stored_recordings(storage, plan.name)
    wanted = [
        (c, spec.sites[i % len(spec.sites)], i)
        for c in spec.cultivars
        for i in range(plan.recordings)
    ]
    todo = [w for w in wanted if recording_stem(w[0], w[1], spec, w[2]) not in have]
    if todo:
        what = f"simulate {plan.name}"
        progress.phase(what, len(todo) * plan.frames_per_recording, "frames")
        files = []
        for cultivar, site, i in todo:
            stem, _ = write_recording(
                folder,
                cultivar,
                site,
                i,
                spec,
                pcfg.camera,
                pcfg.annotation,
                on_frame=lambda _frame: progress.advance(what),
            )
            files.append(folder / "recordings" / f"{stem}.mcap")
        opts = IngestOptions(ingest=pcfg.ingest, annotations=str(folder / "annotations"))
        failed = [s for s in ingest_paths(files, storage, opts) if not s.ok]
        if failed:
            raise StudyError(f"ingest of trip {plan.name}: {failed[0].error}")
        try:
            evaluation.ingest_ground_truth(storage, folder / "ground_truth", pcfg)
        except evaluation.EvaluationError as exc:
            raise StudyError(f"ground truth of trip {plan.name}: {exc}") from exc
        progress.log(f"{plan.name}: {len(files)} recording(s) simulated and ingested")
    else:
        progress.log(f"{plan.name}: in the storage already ({len(have)} recordings), reused")
    labels = folder / "ground_truth"
    fruit_labels = labels if pepper_labels and labels.is_dir() else None
    try:
        b = build(storage, pcfg, trip=plan.name, fruit_labels=fruit_labels, forced_split=plan.split)
    except BuildError as exc:
        raise StudyError(f"build of trip {plan.name}: {exc}") from exc
    if b.parts_built:
        progress.log(
            f"{plan.name}: built {b.parts_built} recording(s), {b.rois} RoIs in {b.seconds:.1f} s "
            f"({b.rois / max(b.seconds, 1e-9):.1f} RoIs/s)"
        )
    facts = trip_facts(storage, plan)
    splits = facts["recordings_by_split"]
    if plan.split is not None and set(splits) != {plan.split}:
        raise StudyError(
            f"trip {plan.name} must be held out whole (split {plan.split}) but holds {splits}: "
            "it was built before as an ordinary trip; give the study a storage of its own"
        )
    return facts


def training_pool_rows(storage: Storage) -> list[dict]:
    """The annotated train/validation RoIs every detector trains on (every trip, every
    cultivar: what `training_data` reads)."""
    return annotated_rois(storage, ALL_CULTIVARS, include_non_target=True)


def check_storage_is_the_studys(storage: Storage, plans: dict[str, TripPlan]) -> None:
    """StudyError, before the study writes anything, when the storage holds frames of trips
    other than the study's (field data): the study's build would make them training data, and
    its simulated trips would be trained on by the next ordinary `train` there."""
    if not storage.keys(FRAMES):
        return
    mine = {p.name for p in plans.values()}
    stored = set(storage.read(FRAMES, columns=["trip"]).column(0).to_pylist())
    if other := sorted(stored - mine):
        raise StudyError(
            f"the storage {storage.root} holds trip(s) {', '.join(other)} besides the study's "
            f"({', '.join(sorted(mine))}): nothing was written; give the study a storage of "
            "its own (--storage)"
        )


def check_training_pool(storage: Storage, cfg: StudyConfig) -> int:
    """Only the training trip may train: StudyError when train or validation data of any other
    trip is in the storage. Returns the annotated training frames."""
    rows = training_pool_rows(storage)
    other = sorted({r["trip"] for r in rows} - {cfg.train_trip})
    if other:
        raise StudyError(
            f"the storage holds train/validation data of trip(s) {', '.join(other)} besides the "
            f"study's training trip {cfg.train_trip}: they would be trained on; give the study "
            "a storage of its own"
        )
    return len({frame_key(r) for r in rows if r["split"] == TRAIN})


def prepare_training_trip(
    storage: Storage,
    pcfg: PipelineConfig,
    cfg: StudyConfig,
    plan: TripPlan,
    inbox: Path,
    progress: StudyProgress,
) -> dict[str, Any]:
    """The training trip, grown by a recording per cultivar while it has fewer annotated
    training frames than the largest size (the pepper detector misses some fruit)."""
    need = max(cfg.sizes)
    for _ in range(cfg.max_growth + 1):
        facts = prepare_trip(storage, pcfg, cfg, plan, inbox, progress, pepper_labels=True)
        available = check_training_pool(storage, cfg)
        if available >= need and facts["recordings_by_split"].get(VALIDATION):
            return {**facts, "annotated_training_frames": available}
        progress.log(f"{plan.name}: {available} annotated training frames < {need}: growing")
        plan = replace(plan, recordings=plan.recordings + 1)
    raise StudyError(
        f"training trip {plan.name}: {available} annotated training frames after "
        f"{cfg.max_growth} extra recordings per cultivar, {need} needed (a lower frame_yield "
        "sizes the trip larger)"
    )


# ------------------------------------------------------------------------------ models


@dataclass(frozen=True)
class ModelRun:
    """One trained model of the study (trained now or reused)."""

    kind: str
    train_frames: int
    seed: int
    name: str
    version: str
    validation: dict
    reused: bool
    seconds: float

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    @property
    def filtered_threshold(self) -> float | None:
        return self.validation.get("filtered_threshold")


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _training_config(config: dict) -> dict:
    """The part of a pipeline config that shapes training (evaluation does not)."""
    return {k: v for k, v in _jsonable(config).items() if k != "evaluation"}


@dataclass
class TrainingPool:
    """The training data as it is now, to tell whether a stored version was trained on it."""

    keys: list[tuple]  # training frame keys of every annotated RoI
    target_keys: list[tuple]  # ... of the target RoIs only
    build_hashes: set[str]
    validation_recordings: list[str]

    @classmethod
    def read(cls, storage: Storage) -> TrainingPool:
        rows = training_pool_rows(storage)
        train = [r for r in rows if r["split"] == TRAIN]
        return cls(
            sorted({frame_key(r) for r in train}),
            sorted({frame_key(r) for r in train if r["is_target"]}),
            {r["build_hash"] for r in rows},
            sorted({r["recording"] for r in rows if r["split"] == VALIDATION}),
        )

    def frame_hashes(self, n: int, seed: int) -> set[str]:
        """The hashes of the frames `training_data` selects for (n, seed) (from every RoI or
        the target RoIs only, as a detector's config says)."""
        out = set()
        for keys in (self.keys, self.target_keys):
            if len(keys) >= n:
                out.add(
                    frames_facts(set(select_frames(keys, n, seed)), n, len(keys))["frames_sha256"]
                )
        return out


def stored_model(
    storage: Storage,
    pcfg: PipelineConfig,
    kind: str,
    request: TrainRequest,
    pool: TrainingPool,
) -> ModelRun | None:
    """A stored version of the model trained on exactly this request and data (same seed,
    frames, epochs, validation recordings, build and training config, code version), or None.
    (A version hashes what it was trained on, but only after the fit; this reads manifests.)"""
    name = detectors.model_name(kind, request.cultivar, request.train_frames)
    want = _training_config(pcfg.to_dict())
    epochs = request.epochs or pcfg.miniinception.epochs
    hashes = pool.frame_hashes(request.train_frames, request.seed)
    for info in storage.list_dir(storage.models_path(name)):
        version = info.base_name
        if version.startswith(".") or version == artefacts.LATEST:
            continue
        path = artefacts.resolve(storage, name, version)
        if path is None:
            continue
        try:
            m = artefacts.read_manifest(storage, path)
            config = json.loads(storage.read_bytes(f"{path}/config.json"))
        except (OSError, ValueError):
            continue
        frames = m.get("train_frames", {})
        built = {h for d in m.get("datasets", {}).values() for h in d.get("build_hashes", [])}
        trained_epochs = m.get("training", {}).get("epochs")  # iterative detectors only
        if (
            m.get("kind") == kind
            and m.get("seed") == request.seed
            and m.get("cultivar") == request.cultivar
            and frames.get("requested") == request.train_frames
            and frames.get("frames_sha256") in hashes
            and built <= pool.build_hashes
            and sorted(m.get("split", {}).get("validation", {}).get("recordings", []))
            == pool.validation_recordings
            and trained_epochs in (None, epochs)
            and m.get("versions", {}).get("peduncle") == package_version()
            and _training_config(config) == want
        ):
            return ModelRun(
                kind,
                request.train_frames,
                request.seed,
                name,
                version,
                m.get("validation", {}),
                True,
                float(m.get("training_seconds", 0.0)),
            )
    return None


def train_models(
    storage: Storage, pcfg: PipelineConfig, cfg: StudyConfig, progress: StudyProgress
) -> list[ModelRun]:
    """Every (size, seed, kind), smallest size first; a stored version on the same inputs is
    reused. Seeds are versions of one name (the seed is in the version hash), named
    ``name@version`` from here on."""
    from . import train as T

    pool = TrainingPool.read(storage)
    jobs = [(n, s, k) for n in cfg.sizes for s in cfg.seeds for k in cfg.kinds]
    progress.phase("train", len(jobs), "models")
    runs = []
    for n, seed, kind in jobs:
        request = TrainRequest(ALL_CULTIVARS, n, cfg.epochs, seed)
        run = stored_model(storage, pcfg, kind, request, pool)
        label = f"{detectors.model_name(kind, ALL_CULTIVARS, n)} seed {seed}"
        if run is None:
            try:
                r = T.train(kind, storage, pcfg, request, _TrainLog(progress, label))
            except TrainError as exc:
                raise StudyError(f"training {label}: {exc}") from exc
            run = ModelRun(kind, n, seed, r.name, r.version, r.validation, False, r.seconds)
        v = run.validation
        progress.advance(
            "train",
            f"{label}: {run.version} {'reused' if run.reused else f'trained in {run.seconds:.0f} s'}"
            f", validation F1 {_num(v.get('f1'))}, after the filter {_num(v.get('filtered_f1'))}",
        )
        runs.append(run)
    return runs


# ------------------------------------------------------------------------------ measuring


@dataclass
class Measured:
    """One model on one trip: its all-cultivar metrics row (trimmed), its detections' counts
    and its pose-error rows (what `evaluation.estimates` takes)."""

    metrics: dict
    detections: list[dict]
    errors: list[dict]


def _measure_key(storage: Storage, pcfg: PipelineConfig, trip: str, run: ModelRun) -> str:
    from .detect import DETECT_VERSION

    parts = storage.read(
        ROIS, columns=["recording_sha256", "build_hash"], filter=pc.field("trip") == trip
    ).to_pylist()
    return sha256_json(
        {
            "ref": run.ref,
            "trip": trip,
            "parts": sorted({(p["recording_sha256"], p["build_hash"]) for p in parts}),
            "filter": asdict(pcfg.filter),
            "pose": asdict(pcfg.pose),
            "evaluation": asdict(pcfg.evaluation),
            "detect": DETECT_VERSION,
            "cache": CACHE_VERSION,
            "code": package_version(),
        }
    )


def cache_path(storage: Storage, trip: str, run: ModelRun) -> str:
    # zlib, not .gz: pyarrow's input streams decompress a .gz name on reading
    return storage.report_path(REPORT_AREA, "cache", trip, f"{run.ref}.json.zlib")


def _row_key(r: dict) -> tuple:
    index = r["pepper_index"]  # None: a target fruit the pepper detector missed
    return (r["recording"], r["stamp_ns"], -1 if index is None else index)


def measure(
    storage: Storage, pcfg: PipelineConfig, trip: str, run: ModelRun
) -> tuple[Measured, bool]:
    """Detect with one model version on one trip and evaluate it (the pipeline's detect and
    evaluate steps), or take the cached result of an earlier run; (result, from the cache)."""
    from . import evaluation
    from .detect import DetectError, detect

    key = _measure_key(storage, pcfg, trip, run)
    path = cache_path(storage, trip, run)
    try:
        cached = json.loads(zlib.decompress(storage.read_bytes(path)))
        if cached.get("key") == key:
            return Measured(**cached["measured"]), True
    except (OSError, ValueError, KeyError, TypeError, zlib.error):
        pass  # no cache or an unusable one: measure
    try:
        s = detect(storage, run.ref, pcfg, trip=trip)
    except DetectError as exc:
        raise StudyError(f"detecting with {run.ref} on {trip}: {exc}") from exc
    if s.errors:
        raise StudyError(f"detecting with {run.ref} on {trip}: {s.errors[0]}")
    try:
        rows = evaluation.evaluate(storage, pcfg, trip=trip, model=run.name)
    except evaluation.EvaluationError as exc:
        raise StudyError(f"evaluating {run.ref} on {trip}: {exc}") from exc
    row = next(
        (r for r in rows if r["cultivar"] == ALL_CULTIVARS and r["model_version"] == run.version),
        None,
    )
    if row is None:
        raise StudyError(f"evaluating {run.ref} on {trip}: no test-split detections")
    where = (pc.field("trip") == trip) & (pc.field("model") == run.name)
    columns = [
        c for c in storage.dataset(DETECTIONS).schema.names if c not in BULKY_DETECTION_COLUMNS
    ]
    dets = storage.read(DETECTIONS, columns=columns, filter=where).to_pylist()
    if {d["model_version"] for d in dets} != {run.version}:
        raise StudyError(f"{trip}: detections of {run.name} are not all of {run.version}")
    errors = []
    if storage.keys(POSE_ERRORS):
        t = storage.read(POSE_ERRORS, filter=where & (pc.field("split") == TEST))
        errors = t.to_pylist()
    out = Measured(
        {c: row.get(c) for c in METRIC_COLUMNS},
        sorted(dets, key=_row_key),
        sorted(errors, key=_row_key),
    )
    data = json.dumps({"key": key, "measured": asdict(out)}, sort_keys=True).encode()
    storage.write_bytes(path, zlib.compress(data, 6))
    return out, False


def measure_trip(
    storage: Storage,
    pcfg: PipelineConfig,
    trip: str,
    runs: list[ModelRun],
    progress: StudyProgress,
) -> dict[str, Measured]:
    """Every model on one trip, by reference."""
    what = f"detect + evaluate {trip}"
    progress.phase(what, len(runs), "models")
    out = {}
    for run in runs:
        out[run.ref], cached = measure(storage, pcfg, trip, run)
        m = out[run.ref].metrics
        progress.advance(
            what,
            f"{run.ref}{' (cached)' if cached else ''}: F1 raw {_num(m['raw_f1_at_operating'])}, "
            f"filtered {_num(m['filtered_f1_at_operating'])}, cut {_num(m['pose_cut_success_rate'])}",
        )
    return out


# ------------------------------------------------------------------------------ figures


def pooled_keys(kind: str, n: int) -> dict[str, str]:
    """The names `estimates` knows a (kind, size)'s seeds pooled under, by figure: one whose
    rows keep their raw thresholds (F1 raw, cut success), one whose rows carry their model's
    filtered threshold (F1 filtered: `estimates` takes one filtered threshold per model, and the
    seeds' differ)."""
    raw, filtered = f"pooled:{kind}:{n}:raw", f"pooled:{kind}:{n}:filtered"
    return {"f1_raw": raw, "f1_filtered": filtered, "cut_success": raw}


def model_keys(ref: str) -> dict[str, str]:
    return dict.fromkeys(FIGURES, ref)


def _verdict(a: str, b: str, lo: float, hi: float) -> str:
    if lo > 0:
        return f"{display_name(a)} beats {display_name(b)}"
    if hi < 0:
        return f"{display_name(b)} beats {display_name(a)}"
    return "no clear difference on this trip"


def pair(
    pairs: dict[str, dict], xs: dict[str, str], ys: dict[str, str], a: str, b: str
) -> dict[str, Any]:
    """The paired difference x - y of each figure (x, y: the names `estimates` knows the two
    sides under, by figure; of kinds a and b), from `estimates`' pairs (keyed by the sorted
    names), with its verdict."""
    out = {}
    for name in FIGURES:
        x, y = xs[name], ys[name]
        key, sign = (f"{x} vs {y}", 1.0) if x < y else (f"{y} vs {x}", -1.0)
        d = pairs.get(key, {}).get(name)
        if d is None:
            out[name] = None
            continue
        lo, hi = sorted(sign * v for v in d["ci95"])
        out[name] = {
            "difference": sign * d["difference"],
            "ci95": [lo, hi],
            "verdict": _verdict(a, b, lo, hi),
        }
    return out


def _spread(points: list[float]) -> dict[str, Any]:
    return {
        "mean": float(np.mean(points)),
        "min": float(min(points)),
        "max": float(max(points)),
        "per_seed": [float(p) for p in points],
    }


@dataclass
class TripResults:
    """One trip's figures: per model (`estimates`, plus the oracle bounds), per (kind, size)
    over the seeds, and the paired comparisons per size."""

    trip: str
    frames: int  # the bootstrap's units
    models: dict[str, dict]  # ref -> figures
    curve: list[dict]  # per (kind, size)
    comparisons: list[dict]  # per size: compare[0] - compare[1]
    heuristic_cut_success: dict | None
    pairs: dict[str, dict] = field(repr=False, default_factory=dict)  # `estimates`' pairs
    points_per_s: dict[str, float | None] = field(default_factory=dict)  # timing: run.json only

    def to_dict(self) -> dict[str, Any]:
        return {
            "trip": self.trip,
            "bootstrap_frames": self.frames,
            "learning_curve": self.curve,
            "comparisons": self.comparisons,
            "heuristic_cut_success": self.heuristic_cut_success,
        }


def trip_results(
    trip: str,
    measured: dict[str, Measured],
    runs: list[ModelRun],
    cfg: StudyConfig,
    pcfg: PipelineConfig,
) -> TripResults:
    """Figures with 95% bootstrap intervals over the trip's frames, all from one
    `evaluation.estimates` call (the same frame resamples for every model, so every difference
    is paired), at the thresholds chosen on validation:

    - per model;
    - per (kind, size): its seeds *pooled* (their detections and cuts summed frame by frame:
      F1 of the pooled counts, the mean cut rate) with its interval, beside the seed mean and
      the seeds' min..max of each model's own figure;
    - per size: compare[0] - compare[1], pooled against pooled (a verdict only when the
      interval excludes 0), and seed against seed.
    """
    from . import evaluation

    by_model = {r.ref: (measured[r.ref].detections, measured[r.ref].errors) for r in runs}
    thresholds = {r.ref: r.filtered_threshold for r in runs}
    groups = {
        (k, n): [r for r in runs if (r.kind, r.train_frames) == (k, n)]
        for k in cfg.kinds
        for n in cfg.sizes
    }
    for (k, n), group in groups.items():
        if len(group) > 1:  # one seed: the model itself
            keys = pooled_keys(k, n)
            errors = [e for r in group for e in by_model[r.ref][1]]
            by_model[keys["f1_raw"]] = ([d for r in group for d in by_model[r.ref][0]], errors)
            by_model[keys["f1_filtered"]] = (
                [
                    {
                        **d,
                        "threshold": d["threshold"]
                        if r.filtered_threshold is None
                        else r.filtered_threshold,
                    }
                    for r in group
                    for d in by_model[r.ref][0]
                ],
                errors,
            )
    figures, pairs = evaluation.estimates(by_model, pcfg, thresholds)
    frames = next(iter(figures.values()), {}).get("bootstrap_frames", 0)
    models = {}
    for r in runs:
        met = measured[r.ref].metrics
        models[r.ref] = {
            **figures.get(r.ref, {}),
            # the best over the threshold grid, chosen on this trip itself: an optimistic bound
            "oracle_f1_raw": met["raw_best_f1"],
            "oracle_f1_filtered": met["filtered_best_f1"],
            "ap_filtered": met["filtered_ap"],
            "targets": met["targets"],
            "peduncles_found": met["peduncles_found"],
        }
    curve = []
    for (kind, n), group in groups.items():
        keys = pooled_keys(kind, n) if len(group) > 1 else model_keys(group[0].ref)
        row: dict[str, Any] = {
            "kind": kind,
            "display_name": display_name(kind),
            "train_frames": n,
            "seeds": [r.seed for r in group],
            "models": [r.ref for r in group],
        }
        for name in FIGURES:
            points = [models[r.ref].get(name) for r in group]
            pooled = figures.get(keys[name], {})
            row[name] = (
                None
                if None in points or pooled.get(name) is None
                else {
                    "pooled": pooled[name],
                    "ci95": pooled[f"{name}_ci95"],
                    **_spread(points),
                }
            )
        for name in ("oracle_f1_raw", "oracle_f1_filtered"):
            points = [models[r.ref][name] for r in group]
            row[name] = None if None in points else _spread(points)
        curve.append(row)
    comparisons = []
    a, b = cfg.compare
    if a in cfg.kinds and b in cfg.kinds:
        for n in cfg.sizes:
            ga = {r.seed: r for r in groups[a, n]}
            gb = {r.seed: r for r in groups[b, n]}
            seeds = sorted(set(ga) & set(gb))
            if not seeds:
                continue
            xs = pooled_keys(a, n) if len(ga) > 1 else model_keys(ga[seeds[0]].ref)
            ys = pooled_keys(b, n) if len(gb) > 1 else model_keys(gb[seeds[0]].ref)
            pooled = pair(pairs, xs, ys, a, b)
            per_seed = {
                s: pair(pairs, model_keys(ga[s].ref), model_keys(gb[s].ref), a, b) for s in seeds
            }
            comp: dict[str, Any] = {"train_frames": n, "a": a, "b": b, "seeds": seeds}
            for name in FIGURES:
                comp[name] = pooled[name] and {
                    **pooled[name],
                    "per_seed": [
                        {"seed": s, **per_seed[s][name]} for s in seeds if per_seed[s][name]
                    ],
                }
            comparisons.append(comp)
    heuristic = None
    first = figures.get(runs[0].ref, {}) if runs else {}
    if first.get("heuristic_cut_success") is not None:  # the old rule: the same for every model
        heuristic = {
            "rate": first["heuristic_cut_success"],
            "ci95": first["heuristic_cut_success_ci95"],
        }
    speed = {r.ref: measured[r.ref].metrics.get("points_per_s") for r in runs}
    return TripResults(trip, frames, models, curve, comparisons, heuristic, pairs, speed)


# ------------------------------------------------------------------------------ choices


@dataclass(frozen=True)
class Choice:
    """What the development trip chose for one kind: the model to deploy."""

    kind: str
    train_frames: int
    seed: int
    ref: str
    figure: str
    dev_value: float  # the chosen model's development figure
    dev_size_means: dict[int, float]  # the seed means per size the size was chosen from

    def to_dict(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "dev_size_means": {str(k): v for k, v in self.dev_size_means.items()},
        }


def _or_low(v: float | None) -> float:
    return -math.inf if v is None else v


def choose(dev: TripResults, runs: list[ModelRun], cfg: StudyConfig) -> dict[str, Choice]:
    """The study's choices, from the development trip's figures only: per kind, the smallest
    size whose seed-mean `cfg.choose_on` is within `cfg.size_tolerance` of the best size's,
    then that size's best seed (ties: the smaller)."""
    out = {}
    figure = cfg.choose_on
    for kind in cfg.kinds:
        means = {
            r["train_frames"]: r[figure]["mean"]
            for r in dev.curve
            if r["kind"] == kind and r[figure] is not None
        }
        if not means:
            raise StudyError(f"development trip {dev.trip}: no {figure} for {kind} to choose on")
        best = max(means.values())
        n = min(s for s, v in means.items() if v >= best - cfg.size_tolerance)
        group = sorted(
            (r for r in runs if (r.kind, r.train_frames) == (kind, n)), key=lambda r: r.seed
        )
        pick = max(group, key=lambda r: (_or_low(dev.models[r.ref][figure]), -r.seed))
        out[kind] = Choice(
            kind, n, pick.seed, pick.ref, figure, dev.models[pick.ref][figure], means
        )
    return out


# ------------------------------------------------------------------------------ the test trip


def final_test(
    storage: Storage,
    pcfg: PipelineConfig,
    cfg: StudyConfig,
    plan: TripPlan,
    runs: list[ModelRun],
    choices: dict[str, Choice],
    inbox: Path,
    progress: StudyProgress,
) -> tuple[dict[str, Any], TripResults, dict[str, Any]]:
    """The held-out test trip, touched once: called after every model is trained and every
    choice made (it takes the choices, and nothing after it chooses anything). Simulated (fresh
    seed), ingested and built only now; every model detected and evaluated on it; the chosen
    models' figures and their paired comparison are the headline."""
    facts = prepare_trip(storage, pcfg, cfg, plan, inbox, progress)
    measured = measure_trip(storage, pcfg, plan.name, runs, progress)
    test = trip_results(plan.name, measured, runs, cfg, pcfg)
    headline: dict[str, Any] = {
        "models": {
            kind: {**c.to_dict(), "test": test.models[c.ref]} for kind, c in choices.items()
        },
        "comparison": None,
    }
    a, b = cfg.compare
    if a in choices and b in choices:
        ra, rb = choices[a].ref, choices[b].ref
        headline["comparison"] = {
            "a": ra,
            "b": rb,
            **pair(test.pairs, model_keys(ra), model_keys(rb), a, b),
        }
    return facts, test, headline


# ------------------------------------------------------------------------------ the run


@dataclass
class StudyResult:
    summary: dict[str, Any]  # what study.json holds
    paths: dict[str, str]  # html, json, csv, run
    run: dict[str, Any]  # this run's facts: timings, what was reused, throughput


def _inbox(
    storage: Storage, inbox: str | Path | None
) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    """Where the simulated trips are written: `inbox`, else the storage's inbox/ (a local
    root), else a temporary folder (a URL root: the trips live on in the datasets)."""
    if inbox is not None:
        return Path(inbox), None
    if storage.local:
        return Path(storage.path("inbox")), None
    tmp = tempfile.TemporaryDirectory(prefix="peduncle-study-")
    return Path(tmp.name), tmp


def run_study(
    cfg: StudyConfig,
    storage: Storage,
    pipeline: PipelineConfig | None = None,
    out: str | Path | None = None,
    progress: StudyProgress | None = None,
    inbox: str | Path | None = None,
) -> StudyResult:
    """The whole study (see the module's docstring), in protocol order; writes the report to
    `out` (a local folder; default the storage's reports/study/)."""
    start = time.perf_counter()
    progress = progress or StudyProgress()
    pcfg = study_pipeline(pipeline or PipelineConfig())
    plans = trip_plans(cfg, pcfg.split)
    folder, tmp = _inbox(storage, inbox)
    seconds: dict[str, float] = {}
    try:
        check_storage_is_the_studys(storage, plans)  # before anything is written
        # 1. data: the training and development trips (the test trip does not exist yet)
        t = time.perf_counter()
        train_facts = prepare_training_trip(storage, pcfg, cfg, plans["train"], folder, progress)
        dev_facts = prepare_trip(storage, pcfg, cfg, plans["dev"], folder, progress)
        check_training_pool(storage, cfg)
        seconds["data"] = time.perf_counter() - t
        # 2. train every (kind, size, seed)
        t = time.perf_counter()
        runs = train_models(storage, pcfg, cfg, progress)
        seconds["train"] = time.perf_counter() - t
        # 3. develop: every model on the development trip
        t = time.perf_counter()
        dev = trip_results(
            cfg.dev_trip, measure_trip(storage, pcfg, cfg.dev_trip, runs, progress), runs, cfg, pcfg
        )
        # 4. choose, from the development trip only
        choices = choose(dev, runs, cfg)
        seconds["develop"] = time.perf_counter() - t
        for c in choices.values():
            progress.log(
                f"chosen on {cfg.dev_trip}: {display_name(c.kind)} {c.train_frames} frames, "
                f"seed {c.seed} ({c.ref}, {c.figure} {c.dev_value:.3f})"
            )
        # 5. the test trip, touched once, now that nothing is left to train or choose
        t = time.perf_counter()
        test_facts, test, headline = final_test(
            storage, pcfg, cfg, plans["test"], runs, choices, folder, progress
        )
        seconds["test"] = time.perf_counter() - t
    finally:
        if tmp is not None:
            tmp.cleanup()
    # 6. the report
    trips = {"train": train_facts, "dev": dev_facts, "test": test_facts}
    summary = study_summary(cfg, pcfg, trips, runs, dev, test, choices, headline)
    seconds["total"] = time.perf_counter() - start
    run = {
        "seconds": seconds,
        "models_trained": sum(not r.reused for r in runs),
        "models_reused": sum(r.reused for r in runs),
        "training_seconds": {r.ref: r.seconds for r in runs},
        "points_per_s": {cfg.dev_trip: dev.points_per_s, cfg.test_trip: test.points_per_s},
    }
    paths = write_study(storage, summary, run, out)
    progress.log(f"study written to {paths['html']} ({seconds['total']:.0f} s)")
    return StudyResult(summary, paths, run)


def study_summary(
    cfg: StudyConfig,
    pcfg: PipelineConfig,
    trips: dict[str, dict],
    runs: list[ModelRun],
    dev: TripResults,
    test: TripResults,
    choices: dict[str, Choice],
    headline: dict[str, Any],
) -> dict[str, Any]:
    """study.json: deterministic for the same inputs (no timings: those are in run.json)."""
    models = []
    for r in runs:
        v = r.validation
        models.append(
            {
                "kind": r.kind,
                "train_frames": r.train_frames,
                "seed": r.seed,
                "name": r.name,
                "version": r.version,
                "ref": r.ref,
                "chosen": choices.get(r.kind) is not None and choices[r.kind].ref == r.ref,
                "validation": {
                    k: v.get(k)
                    for k in ("f1", "threshold", "filtered_f1", "filtered_threshold", "ap")
                },
                "dev": _model_figures(dev.models[r.ref]),
                "test": _model_figures(test.models[r.ref]),
            }
        )
    a, b = cfg.compare
    overtakes = [
        c["train_frames"]
        for c in test.comparisons
        if c["f1_filtered"] and c["f1_filtered"]["ci95"][0] > 0
    ]
    return _clean(
        {
            "study": cfg.to_dict(),
            "protocol": {
                "order": ["data", "train", "develop", "choose", "test", "report"],
                "thresholds": "raw and filtered operating thresholds chosen on the training "
                "trip's validation split when each model is trained (stored in its manifest)",
                "choices_from": cfg.dev_trip,
                "choice_rule": f"per kind: the smallest size whose seed-mean development "
                f"{cfg.choose_on} is within {cfg.size_tolerance} of the best size's, then that "
                "size's best seed",
                "test_trip": cfg.test_trip,
                "test_trip_evaluations": 1,
                "intervals": "95% percentile bootstrap over the trip's frames "
                f"({pcfg.evaluation.bootstrap_samples} resamples, seed {pcfg.evaluation.seed}, "
                "evaluation.estimates); a (kind, size)'s interval is that of its seeds pooled "
                "(detections summed frame by frame), beside the seed mean and min..max; "
                "comparisons are paired (the same resamples for both sides)",
                "oracle": "oracle_* figures are the best over the threshold grid on the "
                "evaluated trip itself: an optimistic bound, not a result",
            },
            "trips": trips,
            "models": models,
            "dev": dev.to_dict(),
            "test": test.to_dict(),
            "choices": {k: c.to_dict() for k, c in choices.items()},
            "headline": headline,
            "findings": {
                "compare": [a, b],
                "sizes_where_a_beats_b_filtered": overtakes,
                # sizes where the seeds' pooled test F1 is higher after the filter than before
                "filtering_raises_f1": {
                    kind: [
                        r["train_frames"]
                        for r in test.curve
                        if r["kind"] == kind
                        and r["f1_raw"]
                        and r["f1_filtered"]
                        and r["f1_filtered"]["pooled"] > r["f1_raw"]["pooled"]
                    ]
                    for kind in cfg.kinds
                },
            },
            "published": PUBLISHED,
            "config": pcfg.to_dict(),
            "code": package_version(),
        }
    )


def _model_figures(m: dict) -> dict:
    keys = [*FIGURES, "heuristic_cut_success", "oracle_f1_raw", "oracle_f1_filtered"]
    out = {k: m.get(k) for k in keys}
    out.update({f"{k}_ci95": m.get(f"{k}_ci95") for k in FIGURES})
    out.update({k: m.get(k) for k in ("ap_filtered", "targets", "peduncles_found")})
    return out


def _clean(value: Any) -> Any:
    """JSON-able, with NaN/inf as None and numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ------------------------------------------------------------------------------ the report


def _num(v: Any, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _interval(v: list | None, digits: int = 3) -> str:
    return "" if not v else f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]"


def _published(kind: str, n: int | None) -> dict | None:
    for p in PUBLISHED:
        if p["kind"] == kind and (p["train_frames"] == n or p["train_frames"] is None):
            return p
    return None


def csv_rows(summary: dict) -> list[dict]:
    """study.csv: one row per (trip, model)."""
    rows = []
    for m in summary["models"]:
        for role in ("dev", "test"):
            f = m[role]
            rows.append(
                {
                    "trip_role": role,
                    "trip": summary["study"][f"{role}_trip"],
                    "kind": m["kind"],
                    "train_frames": m["train_frames"],
                    "seed": m["seed"],
                    "model": m["ref"],
                    "chosen_on_dev": m["chosen"],
                    "validation_threshold": m["validation"]["threshold"],
                    "validation_filtered_threshold": m["validation"]["filtered_threshold"],
                    **{
                        col: val
                        for k in FIGURES
                        for col, val in (
                            (k, f[k]),
                            (f"{k}_lo", (f[f"{k}_ci95"] or [None, None])[0]),
                            (f"{k}_hi", (f[f"{k}_ci95"] or [None, None])[1]),
                        )
                    },
                    "oracle_f1_raw": f["oracle_f1_raw"],
                    "oracle_f1_filtered": f["oracle_f1_filtered"],
                    "heuristic_cut_success": f["heuristic_cut_success"],
                }
            )
    return rows


def _csv_bytes(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if v is None else v for k, v in r.items()})
    return buf.getvalue().encode()


def curve_plot(
    curve: list[dict], kinds: tuple[str, ...], sizes: tuple[int, ...], title: str
) -> str:
    """Learning curves (a PNG data URI): F1 before and after the filter and cut success against
    training frames; per kind the seeds pooled (line), its 95% interval over frames (band) and
    the seeds' min..max (bar); the published figures as open markers (PFH-SVM: a dotted line)."""
    from matplotlib.figure import Figure

    from .report.plots import PALETTE, figure_uri, pinned_style

    panels = (
        ("f1_raw", "F1 before filtering", "raw_f1"),
        ("f1_filtered", "F1 after filtering", "filtered_f1"),
        ("cut_success", "cut success", None),
    )
    with pinned_style():
        fig = Figure(figsize=(12.0, 4.2), layout="constrained")
        for j, (name, label, published) in enumerate(panels):
            ax = fig.add_subplot(1, 3, j + 1)
            for i, kind in enumerate(kinds):
                colour = PALETTE[i % len(PALETTE)]
                rows = [r for r in curve if r["kind"] == kind and r[name] is not None]
                if not rows:
                    continue
                x = [r["train_frames"] for r in rows]
                mean = [r[name]["pooled"] for r in rows]
                ax.fill_between(
                    x,
                    [r[name]["ci95"][0] for r in rows],
                    [r[name]["ci95"][1] for r in rows],
                    color=colour,
                    alpha=0.15,
                    lw=0,
                )
                ax.vlines(
                    x,
                    [r[name]["min"] for r in rows],
                    [r[name]["max"] for r in rows],
                    color=colour,
                    lw=3,
                    alpha=0.6,
                )
                ax.plot(x, mean, "-o", color=colour, ms=4, label=display_name(kind))
                if published:
                    pub = [p for p in PUBLISHED if p["kind"] == kind]
                    for p in pub:
                        if p["train_frames"] is None:
                            ax.axhline(
                                p[published],
                                ls=":",
                                color=colour,
                                lw=1.2,
                                label=f"published {p['system']}",
                            )
                        else:
                            ax.plot(
                                [p["train_frames"]],
                                [p[published]],
                                "o",
                                mfc="none",
                                color=colour,
                                ms=7,
                            )
            if published:
                ax.plot([], [], "o", mfc="none", color="#555555", label="published, by images")
            ax.set_xscale("log")
            shown = (
                {p["train_frames"] for p in PUBLISHED if p["train_frames"]} if published else set()
            )
            ticks = sorted(set(sizes) | shown)
            ax.set_xticks(ticks, [str(s) for s in ticks])
            ax.minorticks_off()
            ax.set_ylim(0, 1)
            ax.set_xlabel("training frames")
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
            if j == 0:
                handles, names = ax.get_legend_handles_labels()
        fig.legend(handles, names, loc="outside lower center", ncol=len(names), fontsize=8)
        fig.suptitle(title, fontsize=10)
        return figure_uri(fig)


TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>Peduncle detectors: the comparative study</title>
<style>
body { font-family: system-ui, sans-serif; max-width: 1250px; margin: 1.5em auto; padding: 0 1em;
       color: #222; line-height: 1.4; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; vertical-align: top; }
td { white-space: nowrap; } td.l { white-space: normal; } .ci { white-space: nowrap; }
th { background: #f2f2f2; } td.l, th.l { text-align: left; }
.ci { color: #666; font-size: 0.9em; } .bound { color: #8a5a00; } .note { color: #555; }
img { max-width: 100%; } pre { background: #f7f7f7; padding: 0.6em; font-size: 0.8em; overflow: auto; }
tr.chosen td { background: #eef7ee; }
</style></head><body>
<h1>Peduncle detectors: the comparative study</h1>
<p>{{ summary_text }}</p>

<h2>Protocol</h2>
<ol>
<li><b>Data</b>: a simulated training trip <code>{{ s.study.train_trip }}</code> (seed {{ s.study.train_seed }}), its
recordings split by recording into train / validation / test; a development trip <code>{{ s.study.dev_trip }}</code>
and a test trip <code>{{ s.study.test_trip }}</code>, each with a fresh seed and held out whole.</li>
<li><b>Train</b>: every detector at every training-set size ({{ s.study.sizes|join(', ') }} frames) and seed
({{ s.study.seeds|join(', ') }}); {{ s.protocol.thresholds }}.</li>
<li><b>Develop and choose</b> on <code>{{ s.protocol.choices_from }}</code> only: {{ s.protocol.choice_rule }}.</li>
<li><b>Test</b>: <code>{{ s.protocol.test_trip }}</code> is simulated, built and evaluated only after every model is
trained and every choice made, once.</li>
<li><b>Intervals</b>: {{ s.protocol.intervals }}. A comparison says "A beats B" only when its interval excludes 0.
<span class="bound">Oracle figures</span> are the best over the threshold grid on the evaluated trip: an optimistic
bound, never a result.</li>
</ol>

<h2>Trips</h2>
<table><tr><th class="l">role</th><th class="l">trip</th><th>seed</th><th>recordings</th><th class="l">by split</th>
<th>frames</th><th>frames with RoIs</th><th>RoIs</th></tr>
{% for role, t in s.trips.items() %}<tr><td class="l">{{ role }}</td><td class="l">{{ t.trip }}</td><td>{{ t.simulator_seed }}</td>
<td>{{ t.recordings }}</td><td class="l">{% for k, v in t.recordings_by_split.items() %}{{ k }} {{ v }} {% endfor %}</td>
<td>{{ t.frames }}</td><td>{{ t.frames_with_rois }}</td><td>{{ t.rois }}</td></tr>
{% endfor %}</table>
<p class="note">Annotated training frames available: {{ s.trips.train.annotated_training_frames }}.</p>

<h2>Headline: the models chosen on the development trip, on the test trip</h2>
<table><tr><th class="l">detector</th><th>training frames</th><th>seed</th><th>F1 raw</th><th>F1 filtered</th>
<th class="bound">oracle F1 filtered</th><th>cut success</th><th class="l">model</th></tr>
{% for kind, h in s.headline.models.items() %}<tr><td class="l">{{ kind|kind }}</td><td>{{ h.train_frames }}</td><td>{{ h.seed }}</td>
<td>{{ h.test.f1_raw|num }} <span class="ci">{{ h.test.f1_raw_ci95|interval }}</span></td>
<td>{{ h.test.f1_filtered|num }} <span class="ci">{{ h.test.f1_filtered_ci95|interval }}</span></td>
<td class="bound">{{ h.test.oracle_f1_filtered|num }}</td>
<td>{{ h.test.cut_success|pct }} <span class="ci">{{ h.test.cut_success_ci95|pctinterval }}</span></td>
<td class="l"><code>{{ h.ref }}</code></td></tr>
{% endfor %}</table>
{% if s.headline.comparison %}<p>Paired, on the test trip: {% for name in figures %}{% set c = s.headline.comparison.get(name) %}{% if c %}
{{ labels[name] }}: {{ c.difference|num }} <span class="ci">{{ c.ci95|interval }}</span> ({{ c.verdict }}){% if not loop.last %}; {% endif %}{% endif %}{% endfor %}.</p>{% endif %}
{% if s.test.heuristic_cut_success %}<p>The robot's old rule (straight above the fruit's top) on the test trip: cut success
{{ s.test.heuristic_cut_success.rate|pct }} <span class="ci">{{ s.test.heuristic_cut_success.ci95|pctinterval }}</span>.</p>{% endif %}

{% for role in ("test", "dev") %}{% set t = s[role] %}
<h2>Learning curves: {{ "test" if role == "test" else "development" }} trip <code>{{ t.trip }}</code>
({{ t.bootstrap_frames }} frames){% if role == "dev" %}: what the choices were made on{% endif %}</h2>
<img alt="learning curves, {{ role }}" src="{{ plots[role] }}">
<table><tr><th class="l">detector</th><th>frames</th><th>seeds</th><th>F1 raw: seeds pooled <span class="ci">[95%]</span><br><span class="ci">seed mean (min..max)</span></th>
<th>F1 filtered</th><th class="bound">oracle F1 filtered (bound): seed mean (min..max)</th><th>cut success</th><th>published F1 raw / filtered</th></tr>
{% for r in t.learning_curve %}{% set p = published(r.kind, r.train_frames) %}<tr><td class="l">{{ r.display_name }}</td><td>{{ r.train_frames }}</td><td>{{ r.seeds|length }}</td>
{% for name in figures %}{% set f = r[name] %}<td>{% if f %}{% if name == "cut_success" %}{{ f.pooled|pct }} <span class="ci">{{ f.ci95|pctinterval }}</span><br><span class="ci">{{ f.mean|pct }} ({{ f.min|pct }}..{{ f.max|pct }})</span>{% else %}{{ f.pooled|num }} <span class="ci">{{ f.ci95|interval }}</span><br><span class="ci">{{ f.mean|num }} ({{ f.min|num }}..{{ f.max|num }})</span>{% endif %}{% else %}-{% endif %}</td>
{% if name == "f1_filtered" %}<td class="bound">{% if r.oracle_f1_filtered %}{{ r.oracle_f1_filtered.mean|num }} ({{ r.oracle_f1_filtered.min|num }}..{{ r.oracle_f1_filtered.max|num }}){% else %}-{% endif %}</td>{% endif %}{% endfor %}
<td>{% if p %}{{ p.raw_f1|num }} / {{ p.filtered_f1|num }}{% if p.train_frames is none %} (size not given){% endif %}{% else %}-{% endif %}</td></tr>
{% endfor %}</table>
{% if t.comparisons %}<h3>{{ s.findings.compare[0]|kind }} against {{ s.findings.compare[1]|kind }}, paired, per size: seeds pooled, then seed against seed</h3>
<table><tr><th>frames</th><th class="l">figure</th><th>difference <span class="ci">[95%]</span></th><th class="l">verdict</th><th class="l">seed against seed</th></tr>
{% for c in t.comparisons %}{% for name in figures %}{% set f = c[name] %}<tr>{% if loop.first %}<td rowspan="{{ figures|length }}">{{ c.train_frames }}</td>{% endif %}<td class="l">{{ labels[name] }}</td>
{% if f %}<td>{{ f.difference|num }} <span class="ci">{{ f.ci95|interval }}</span></td><td class="l">{{ f.verdict }}</td>
<td class="l">{% for p in f.per_seed %}seed {{ p.seed }}: {{ p.difference|num }} <span class="ci">{{ p.ci95|interval }}</span>{% if p.verdict.endswith("difference on this trip") %}{% else %} ({{ p.verdict }}){% endif %}{% if not loop.last %}; {% endif %}{% endfor %}</td>{% else %}<td>-</td><td></td><td></td>{% endif %}</tr>
{% endfor %}{% endfor %}</table>{% endif %}
{% endfor %}

<h2>Choices made on the development trip</h2>
<table><tr><th class="l">detector</th><th class="l">figure</th><th class="l">seed means per size</th><th>chosen size</th><th>chosen seed</th><th>its value</th><th class="l">model</th></tr>
{% for kind, c in s.choices.items() %}<tr><td class="l">{{ kind|kind }}</td><td class="l">{{ c.figure }}</td>
<td class="l">{% for n, v in c.dev_size_means.items() %}{{ n }}: {{ v|num }}<br>{% endfor %}</td><td>{{ c.train_frames }}</td><td>{{ c.seed }}</td><td>{{ c.dev_value|num }}</td><td class="l"><code>{{ c.ref }}</code></td></tr>
{% endfor %}</table>

<h2>Every model</h2>
<table><tr><th class="l">detector</th><th>frames</th><th>seed</th><th class="l">version</th><th>validation F1 / filtered</th>
<th>thresholds: raw (own scale) / filtered (0..1)</th><th>dev F1 filtered</th><th>test F1 raw</th><th>test F1 filtered</th><th>test cut success</th></tr>
{% for m in s.models %}<tr{% if m.chosen %} class="chosen"{% endif %}><td class="l">{{ m.kind|kind }}</td><td>{{ m.train_frames }}</td><td>{{ m.seed }}</td><td class="l"><code>{{ m.version }}</code></td>
<td>{{ m.validation.f1|num }} / {{ m.validation.filtered_f1|num }}</td><td>{{ m.validation.threshold|num }} / {{ m.validation.filtered_threshold|num }}</td>
<td>{{ m.dev.f1_filtered|num }}</td><td>{{ m.test.f1_raw|num }} <span class="ci">{{ m.test.f1_raw_ci95|interval }}</span></td>
<td>{{ m.test.f1_filtered|num }} <span class="ci">{{ m.test.f1_filtered_ci95|interval }}</span></td>
<td>{{ m.test.cut_success|pct }} <span class="ci">{{ m.test.cut_success_ci95|pctinterval }}</span></td></tr>
{% endfor %}</table>
<p class="note">Highlighted: the models chosen on the development trip.</p>

<h2>Published figures (real greenhouse data)</h2>
<table><tr><th class="l">system</th><th>F1 raw</th><th>F1 filtered</th><th>points/s</th></tr>
{% for p in s.published %}<tr><td class="l">{{ p.system }}</td><td>{{ p.raw_f1|num }}</td><td>{{ p.filtered_f1|num }}</td><td>{{ p.points_per_s|num(0) }}</td></tr>
{% endfor %}</table>
<p class="note">The published figures are the best F1 over thresholds on real data (our oracle columns are the
comparable ones); ours are on the synthetic greenhouse.</p>

<h2>Configuration</h2>
<pre>{{ config_json }}</pre>
<p class="note">peduncle {{ s.code }}. Timings and throughput of this run: run.json beside this file.</p>
</body></html>
"""

LABELS = {"f1_raw": "F1 raw", "f1_filtered": "F1 filtered", "cut_success": "cut success"}


def _pct(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


def _pct_interval(v: list | None) -> str:
    return "" if not v else f"[{100 * v[0]:.0f}%, {100 * v[1]:.0f}%]"


def summary_text(s: dict) -> str:
    """The study in a few sentences (what the headline table says)."""
    a, b = s["findings"]["compare"]
    t = s["trips"]["test"]
    parts = [
        f"On the test trip {t['trip']} ({t['frames']} frames, fresh seed {t['simulator_seed']}), "
        "at the operating thresholds chosen on validation,"
    ]
    models = s["headline"]["models"]
    parts.append(
        "; ".join(
            f"{display_name(k)} (chosen on {s['protocol']['choices_from']}: {h['train_frames']} "
            f"frames, seed {h['seed']}) reaches filtered F1 {_num(h['test']['f1_filtered'])} "
            f"{_interval(h['test']['f1_filtered_ci95'])}"
            for k, h in models.items()
        )
        + "."
    )
    comp = s["headline"]["comparison"]
    if comp and comp.get("f1_filtered"):
        parts.append(f"Chosen against chosen: {comp['f1_filtered']['verdict']} after filtering.")
    sizes = s["findings"]["sizes_where_a_beats_b_filtered"]
    if a in models and b in models:
        parts.append(
            f"Over the learning curve {display_name(a)} beats {display_name(b)} after filtering at "
            + (f"{', '.join(map(str, sizes))} training frames." if sizes else "no size studied.")
        )
    return " ".join(parts)


def render_html(summary: dict) -> str:
    import jinja2

    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    env.filters.update(
        num=_num, interval=_interval, pct=_pct, pctinterval=_pct_interval, kind=display_name
    )
    cfg = summary["study"]
    plots = {
        role: curve_plot(
            summary[role]["learning_curve"],
            tuple(cfg["kinds"]),
            tuple(cfg["sizes"]),
            f"{'test' if role == 'test' else 'development'} trip {summary[role]['trip']}: "
            "seeds pooled (line), its 95% interval over frames (band), the seeds' min..max (bar)",
        )
        for role in ("test", "dev")
    }
    return env.from_string(TEMPLATE).render(
        s=summary,
        plots=plots,
        figures=FIGURES,
        labels=LABELS,
        published=_published,
        summary_text=summary_text(summary),
        config_json=json.dumps(summary["config"], indent=2, sort_keys=True),
    )


def write_study(
    storage: Storage, summary: dict, run: dict, out: str | Path | None = None
) -> dict[str, str]:
    """study.html, study.json, study.csv and run.json into `out` (a local folder) or the
    storage's reports/study/; each file written whole or not at all."""
    files = {
        "html": ("study.html", render_html(summary).encode()),
        "json": (
            "study.json",
            (json.dumps(summary, indent=2, sort_keys=True, allow_nan=False) + "\n").encode(),
        ),
        "csv": ("study.csv", _csv_bytes(csv_rows(summary))),
        "run": ("run.json", (json.dumps(_clean(run), indent=2, sort_keys=True) + "\n").encode()),
    }
    paths = {}
    for what, (name, data) in files.items():
        if out is None:
            path = storage.report_path(REPORT_AREA, name)
            storage.write_bytes(path, data)
            paths[what] = storage.location(path)
        else:
            path = Path(out) / name
            with atomic_file(path) as fh:
                fh.write(data)
            paths[what] = str(path)
    return paths
