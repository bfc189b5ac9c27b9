"""Prefect flows: the whole field trip, and reprocessing one cultivar.

``field-trip``: new recordings (an inbox directory or given paths) -> ingest -> build -> train
(if asked, or if a model does not exist yet) -> detect -> evaluate -> report. Each step is a
subflow or a task; the steps are incremental over the datasets (a recording already ingested is
skipped, a part already built or detected with the same hashes is kept), so a rerun after a crash
resumes where the last run stopped and a rerun of a finished run changes nothing.

``reprocess-cultivar``: one cultivar from its frames onward (build, optionally retrain that
cultivar's own models, detect, evaluate and report every trip it appears in).

Thin wiring over ``peduncle.fieldtrip``, ``peduncle.evaluation`` and ``peduncle.report``; tasks
pass paths, names and small summaries.
"""

from __future__ import annotations

import csv
import io
import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_link_artifact, create_table_artifact

from peduncle import evaluation, fieldtrip, report
from peduncle.config import PipelineConfig
from peduncle.export import export_trip
from peduncle.ingest import recordings
from peduncle.storage import Storage

from .build import build_flow
from .detect import detect_flow
from .ingest import ingest_flow
from .runners import TRANSIENT_RETRIES, dask_cluster, on, storage_slot
from .train import train_flow


@task(name="find trips", **TRANSIENT_RETRIES)
def find_trips(
    storage: str | None,
    inbox: str | None,
    paths: list[str] | None,
    annotations: str | None,
    ground_truth: str | None,
    facts: dict[str, str | None] | None = None,
) -> list[dict[str, Any]]:
    """Each trip of the inbox (or the given paths) and what is new in it (`facts`: the run's
    trip facts for recordings that name none); warns of what of the inbox is not read, of
    copies of one recording in two trips (read once), and of stored recordings that keep
    other facts than those given."""
    plans = [
        fieldtrip.plan_trip(Storage(storage), t, facts)
        for t in fieldtrip.find_trips(inbox, paths, annotations, ground_truth)
    ]
    plans, copies = fieldtrip.read_once(plans)
    kept = fieldtrip.kept_values(plans, facts or {})
    for note in fieldtrip.passed_over(inbox) + copies + kept:
        get_run_logger().warning("%s", note)
    return [p.to_dict() for p in plans]


@task(name="refuse unnamed files", **TRANSIENT_RETRIES)
def refuse_unnamed(storage: str | None, unnamed: dict[str, str]) -> list[str]:
    """Record each file whose name is not UTF-8 in ingest_errors; their errors."""
    return [recordings.record_unnamed(Storage(storage), f, sha).error for f, sha in unnamed.items()]


@task(name="trips of this run", **TRANSIENT_RETRIES)
def trips_of(storage: str | None, hashes: dict[str, str], before: list[str]) -> list[str]:
    """The trips the run's recordings are in now, and those they were in before it (one that
    lost a recording to another trip is evaluated and reported again)."""
    return sorted(set(fieldtrip.trips_of(Storage(storage), hashes)) | set(before))


@task(name="retire trip", **TRANSIENT_RETRIES, task_run_name="retire {trip}")
def retire_trip(storage: str | None, config: dict[str, Any], trip: str) -> int:
    """A trip left without recordings: its figures, reports and exports go (they describe data
    that is now in other trips)."""
    return fieldtrip.retire_trip(
        Storage(storage), PipelineConfig.from_dict(config), trip
    ).metrics_parts


@task(name="read ground truth", **TRANSIENT_RETRIES)
def ground_truth(storage: str | None, directory: str, config: dict, trip: str | None) -> int:
    return evaluation.ingest_ground_truth(
        Storage(storage),
        directory,
        PipelineConfig.from_dict(config),
        trip,
        on_warning=lambda text: get_run_logger().warning("%s", text),
    )


@task(name="export", **TRANSIENT_RETRIES, task_run_name="export {trip} {model}")
def export(storage: str | None, trip: str, model: str) -> str:
    """The Foxglove MCAP of a trip's detections with one model (exports/<trip>/<model>.mcap)."""
    return export_trip(Storage(storage), trip, model)[0]


@task(name="evaluate", **TRANSIENT_RETRIES, task_run_name="evaluate {trip}")
def evaluate(storage: str | None, config: dict[str, Any], trip: str) -> int:
    cfg, logger = PipelineConfig.from_dict(config), get_run_logger()
    return len(evaluation.evaluate(Storage(storage), cfg, trip=trip, on_warning=logger.warning))


@task(name="report", **TRANSIENT_RETRIES, task_run_name="report {trip}")
def write_report(storage: str | None, config: dict[str, Any], trip: str) -> list[str]:
    paths = report.write_reports(Storage(storage), PipelineConfig.from_dict(config), trip)
    for w in paths.warnings:  # figures of older data than the trip's (`trips` says stale)
        get_run_logger().warning(w)
    publish(Storage(storage), trip, paths)
    return [str(p) for p in paths.html]


@task(name="report (unlabelled)", **TRANSIENT_RETRIES, task_run_name="report {trip} (unlabelled)")
def write_unlabelled_report(storage: str | None, trip: str) -> list[str]:
    paths = report.write_unlabelled_reports(Storage(storage), trip)
    publish(Storage(storage), trip, paths)
    return paths.html


def _link(location: str) -> str:
    """A storage location as a link the UI can open (local paths as file:// URLs)."""
    return location if "://" in location else Path(location).resolve().as_uri()


def _artifact_key(*parts: str) -> str:
    """Prefect artifact keys: lowercase letters, digits and dashes."""
    return re.sub(r"[^a-z0-9-]+", "-", "-".join(parts).lower()).strip("-")


def publish(storage: Storage, trip: str, paths: report.ReportPaths) -> None:
    """The run's artifacts in the Prefect UI: a link to each report page, and the headline
    figures as a table."""
    if paths.index:
        create_link_artifact(
            link=_link(paths.index),
            link_text="every trip's reports",
            key="report-index",
            description="The reports index of the storage root: every trip, every trend page",
        )
    for page in paths.html:
        create_link_artifact(
            link=_link(page),
            link_text=f"{trip}: {Path(page).name}",
            key=_artifact_key("report", trip, Path(page).stem),
            description=f"Report page {Path(page).name} of trip {trip}",
        )
    if paths.csv:
        text = storage.read_bytes(storage.fs_path(paths.csv)).decode()
        create_table_artifact(
            table=list(csv.DictReader(io.StringIO(text))),
            key=_artifact_key("headline", trip),
            description=f"Headline figures of trip {trip} ({Path(paths.csv).name})",
        )


class Steps:
    """One line per step of a run (what it did, in how long, how fast): logged when the step
    ends, so the terminal and the Prefect UI show the run's progress, and returned with the
    run's result (the command line prints them as a table)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    @contextmanager
    def step(self, name: str) -> Iterator[dict[str, Any]]:
        row: dict[str, Any] = {"step": name, "done": "", "items": 0, "unit": ""}
        t0 = time.perf_counter()
        yield row
        row["seconds"] = round(time.perf_counter() - t0, 3)
        rate = (
            f" ({row['items'] / row['seconds']:.1f} {row['unit']}/s)"
            if row["unit"] and row["seconds"] > 0
            else ""
        )
        get_run_logger().info("step %s: %s in %.1f s%s", name, row["done"], row["seconds"], rate)
        self.rows.append(row)


def _train(
    storage: str | None,
    cfg: dict[str, Any],
    specs: list[fieldtrip.ModelSpec],
    seed: int,
    dask: str | None,
    steps: Steps,
) -> None:
    """One train subflow per (cultivar, training-set size), for the kinds that need it."""
    groups: dict[tuple[str, int | None], list[str]] = {}
    for s in specs:
        groups.setdefault((s.cultivar, s.train_frames), []).append(s.kind)
    for (cultivar, frames), kinds in groups.items():
        with steps.step(f"train {cultivar}" + (f" {frames} frames" if frames else "")) as st:
            results = on(train_flow, dask)(
                storage=storage,
                cultivar=cultivar,
                train_frames=frames,
                seed=seed,
                models=kinds,
                parallel=dask is not None,  # on Dask: one model per worker
                share_cores=dask is None,
                config=cfg,
            )
            st["done"] = ", ".join(
                f"{r['ref']} (validation F1 {_fmt(r['validation'].get('f1'))})"
                for r in results.values()
            )
            st.update(items=len(results), unit="models")


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def _detect_evaluate_report(
    storage: str | None,
    cfg: dict[str, Any],
    models: list[str],
    trips: list[str],
    dask: str | None,
    steps: Steps,
    cultivar: str | None = None,
) -> dict[str, list[str]]:
    emptied = [t for t in trips if not fieldtrip.trip_has_frames(Storage(storage), t)]
    for trip in emptied:
        with steps.step(f"retire {trip}") as st:
            get_run_logger().warning(
                "trip %s has no recordings left (they moved to other trips): its metrics, "
                "reports and exports are removed",
                trip,
            )
            st["done"] = f"{retire_trip(storage, cfg, trip)} metrics part(s) removed"
    trips = [t for t in trips if t not in emptied]
    for name in models:
        for trip in trips:
            with steps.step(f"detect {trip} {name}") as st:
                d = on(detect_flow, dask)(
                    model=name, storage=storage, cultivar=cultivar, trip=trip, config=cfg
                )
                export(storage, trip, name)
                st["done"] = (
                    f"{d['parts_built']} recording(s) ({d['parts_up_to_date']} up to date), "
                    f"{d['rois']} RoIs, {d['poses']} poses, {len(d['errors'])} errors"
                )
                st.update(items=d["rois"], unit="RoIs")
    reports = {}
    for trip in trips:
        with steps.step(f"evaluate and report {trip}") as st:
            if report.is_unlabelled(Storage(storage), trip):
                get_run_logger().info(
                    "trip %s has no annotations yet: a detections-only report (evaluated when "
                    "its labels arrive)",
                    trip,
                )
                reports[trip] = write_unlabelled_report(storage, trip)
            elif n := evaluate(storage, cfg, trip):
                reports[trip] = write_report(storage, cfg, trip)
                st.update(items=n, unit="metrics rows")
            else:
                split = cfg["evaluation"]["split"]
                get_run_logger().warning(
                    "trip %s has no %s-split RoIs to evaluate: no report (all its recordings "
                    "are training data; use --split test for a held-out trip)",
                    trip,
                    split,
                )
            st["done"] = f"{len(reports.get(trip, []))} report page(s)"
    return reports


def _ingest(
    storage: str | None,
    p: dict[str, Any],
    trip: str | None,
    cfg: dict[str, Any],
    facts_if_missing: dict[str, str],
    dask: str | None,
    steps: Steps,
) -> list[str]:
    """One trip plan's ingest: its new and relabelled recordings into `trip`, then the stored
    ones whose frames lack the site or date given, again where they are (`fill_ingests`: their
    stored facts and labels kept); the files that failed."""
    runs = []
    if p["new"] or p["relabel"]:
        runs.append(
            {
                "paths": p["new"] + p["relabel"],
                "annotations": p["annotations"],
                "trip": trip,
                "facts_if_missing": facts_if_missing,
            }
        )
    for f, missing in p["fill"].items():
        get_run_logger().info("%s is ingested again: %s", f, fieldtrip.fill_reason(missing))
    runs += fieldtrip.fill_ingests(fieldtrip.TripPlan(**p))
    if not runs:
        return []
    failures = []
    with steps.step(f"ingest {p['name'] or 'recordings'}") as st:
        done = [
            s
            for args in runs
            for s in on(ingest_flow, dask)(storage=storage, ingest_config=cfg["ingest"], **args)
        ]
        frames = sum(s["frames"] for s in done)
        failed = sum(s["status"] == "failed" for s in done)
        failures += [s["file"] for s in done if s["status"] == "failed"]
        st["done"] = f"{len(done)} recording(s), {failed} failed, {frames} frames"
        st.update(items=frames, unit="frames")
    return failures


@flow(name="field-trip", log_prints=True)
def field_trip_flow(
    inbox: str | None = None,
    paths: list[str] | None = None,
    storage: str | None = None,
    annotations: str | None = None,
    ground_truth_dir: str | None = None,
    trip: str | None = None,
    cultivar_if_missing: str | None = None,
    site_if_missing: str | None = None,
    date_if_missing: str | None = None,
    split: str | None = None,
    train: bool = False,
    models: list[str] | None = None,
    train_frames: list[int] | None = None,
    size_models: list[str] | None = None,
    seed: int = 0,
    config: PipelineConfig | None = None,
    task_runner: str = "local",
    dask_address: str | None = None,
    dask_workers: int = 2,
) -> dict[str, Any]:
    """Process an inbox end to end: one trip folder, or a folder of trip folders (each named
    by its folder), or `paths`; an inbox without recordings is a run with nothing new.
    `cultivar_if_missing`, `site_if_missing`, `date_if_missing`: for recordings whose metadata
    names none (ROS 1 bags); a recording that names its own keeps it.
    Recordings already ingested are skipped, unless their annotations changed since (they
    are ingested again, and build and detection redo those recordings only) or their stored
    frames lack the site or date given (ingested again to fill it in, their labels kept).
    `split`: put the trip's new recordings in this split (e.g. test, for a held-out trip).
    `train`: retrain even if models exist (else only missing ones are trained). `models`:
    kinds (default both);
    `train_frames`: also train size variants (e.g. [41, 74]) for the training-set-size
    comparison, of the `size_models` kinds (default: every kind of `models`). `config`: the
    pipeline config (default: the study's values). `task_runner`: local or dask (a scheduler at
    `dask_address`, else a local cluster of `dask_workers` processes). Runs on one storage root
    take turns (`storage_slot`)."""
    logger = get_run_logger()
    cfg = (config or PipelineConfig()).to_dict()
    steps = Steps()
    given = {"cultivar": cultivar_if_missing, "site": site_if_missing, "date": date_if_missing}
    facts_if_missing = {k: v for k, v in given.items() if v}
    with steps.step("find trips") as st:  # reads only: an empty inbox writes nothing
        plans = find_trips(storage, inbox, paths, annotations, ground_truth_dir, facts_if_missing)
        hashes = {f: h for p in plans for f, h in p["hashes"].items()}
        st["done"] = f"{len(plans)} trip(s), {len(hashes)} recording(s)"
        st.update(items=len(hashes), unit="recordings")
    unnamed = {f: h for p in plans for f, h in p["unnamed"].items()}
    for error in refuse_unnamed(storage, unnamed) if unnamed else []:
        logger.warning("failed: %s", error)
    failures = list(unnamed)  # the files that failed (`peduncle run` exits 1)
    if not hashes:
        logger.info("nothing new: no recordings in %s", inbox or paths)
        return {
            "trips": [],
            "trained": [],
            "reports": {},
            "nothing_new": True,
            "failed": failures,
            "steps": steps.rows,
        }
    with (
        storage_slot(storage, logger),
        dask_cluster(task_runner, dask_address, dask_workers) as dask,
    ):
        for p in plans:
            logger.info(
                "trip %s: %d recording(s): %d new, %d relabelled, %d to fill in, %d already "
                "ingested",
                p["name"] or p["folder"] or "(given paths)",
                len(p["recordings"]),
                len(p["new"]),
                len(p["relabel"]),
                len(p["fill"]),
                len(p["done"]) - len(p["relabel"]) - len(p["fill"]),
            )
            for f, left in fieldtrip.moved_by_labels(
                fieldtrip.TripPlan(**p), trip or p["name"]
            ).items():
                logger.warning(
                    "%s is ingested into trip %s, but its annotations here differ: it is ingested "
                    "again with them into trip %s, and leaves %s",
                    f,
                    left,
                    trip or p["name"],
                    left,
                )
            kept = fieldtrip.kept_elsewhere(fieldtrip.TripPlan(**p), trip or p["name"])
            for f, where in kept.items():
                logger.warning(
                    "%s is already ingested into trip %s (the same bytes): it stays there "
                    "(`peduncle ingest FILE --trip %s` moves it)",
                    f,
                    where,
                    trip or p["name"],
                )
            failures += _ingest(storage, p, trip or p["name"], cfg, facts_if_missing, dask, steps)
            # a folder's truth is its trip's only: a copy of a trip folder with other truth once
            # replaced the truth (and the figures) of the trip its recordings stay in
            if p["ground_truth"] and not ground_truth(
                storage, p["ground_truth"], cfg, trip or p["name"]
            ):
                logger.warning(
                    "the ground truth in %s matches no frame of trip %s (its recordings are in "
                    "other trips): not used",
                    p["ground_truth"],
                    trip or p["name"] or "(its recordings' trip)",
                )
        if not any(p["new"] or p["relabel"] or p["fill"] for p in plans):
            logger.info("nothing new to ingest: the later steps resume what is unfinished")
        trips = trips_of(
            storage, hashes, sorted({t for p in plans for t in p["stored_in"].values()})
        )
        if not trips:
            raise RuntimeError("no recording of this run could be ingested (see the ingest errors)")
        fruit_labels = next((p["ground_truth"] for p in plans if p["ground_truth"]), None)
        with steps.step("build") as st:
            b = on(build_flow, dask)(
                storage=storage, fruit_labels=fruit_labels, split=split, config=cfg
            )
            st["done"] = _built(b)
            st.update(items=b["frames"], unit="frames")
        specs = fieldtrip.model_specs(models, "all", train_frames, size_models)
        needed = fieldtrip.to_train(Storage(storage), specs, train)
        if needed:
            logger.info("training %s", ", ".join(s.name for s in needed))
            _train(storage, cfg, needed, seed, dask, steps)
        reports = _detect_evaluate_report(storage, cfg, [s.name for s in specs], trips, dask, steps)
        for trip_name, html in reports.items():
            logger.info("report for %s: %s", trip_name, ", ".join(html))
        return {
            "trips": trips,
            "trained": [s.name for s in needed],
            "reports": reports,
            "failed": failures,
            "steps": steps.rows,
        }


def _built(b: dict[str, Any]) -> str:
    return (
        f"{b['parts_built']} recording(s) ({b['parts_up_to_date']} up to date), "
        f"{b['frames']} frames, {b['rois']} RoIs, {len(b['errors'])} frame errors"
    )


@flow(name="reprocess-cultivar", log_prints=True)
def reprocess_cultivar_flow(
    cultivar: str,
    storage: str | None = None,
    retrain: bool = False,
    models: list[str] | None = None,
    seed: int = 0,
    config: PipelineConfig | None = None,
    task_runner: str = "local",
    dask_address: str | None = None,
    dask_workers: int = 2,
) -> dict[str, Any]:
    """Everything for one cultivar from its frames onward: rebuild what changed, retrain the
    cultivar's own models if asked, detect with the latest model for the cultivar (its own, else
    the all-cultivar one), evaluate and report every trip it appears in."""
    cfg = (config or PipelineConfig()).to_dict()
    trips = fieldtrip.cultivar_trips(Storage(storage), cultivar)
    if not trips:
        raise ValueError(f"no frames of cultivar {cultivar!r} in {Storage(storage).root}")
    logger = get_run_logger()
    steps = Steps()
    with (
        storage_slot(storage, logger),
        dask_cluster(task_runner, dask_address, dask_workers) as dask,
    ):
        with steps.step(f"build {cultivar}") as st:
            b = on(build_flow, dask)(storage=storage, cultivar=cultivar, config=cfg)
            st["done"] = _built(b)
            st.update(items=b["frames"], unit="frames")
        own = fieldtrip.model_specs(models, cultivar)
        if retrain:
            _train(storage, cfg, own, seed, dask, steps)
        names = fieldtrip.models_for(Storage(storage), own, cultivar)
        logger.info("reprocessing %s on trip(s) %s with %s", cultivar, trips, names)
        reports = _detect_evaluate_report(storage, cfg, names, trips, dask, steps, cultivar)
        return {
            "cultivar": cultivar,
            "trips": trips,
            "models": names,
            "reports": reports,
            "steps": steps.rows,
        }
