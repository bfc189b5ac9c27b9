"""The `peduncle` command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from . import detectors
from .config import PipelineConfig

console = Console(stderr=True)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
        console=console,
    )


def _choices(value: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    if value == "all":
        return known
    items = tuple(v.strip() for v in value.split(",") if v.strip())
    bad = [v for v in items if v not in known]
    if bad:
        raise SystemExit(f"unknown {what} {', '.join(bad)} (known: {', '.join(known)}, or all)")
    return items


def cmd_simulate(args: argparse.Namespace) -> int:
    from .sim.params import cultivar_names, site_names
    from .sim.trip import TripSpec, write_trip

    cfg = PipelineConfig.load(args.config, args.set)
    spec = TripSpec(
        cultivars=_choices(args.cultivar, cultivar_names(), "cultivar"),
        sites=_choices(args.site, site_names(), "site"),
        recordings=args.recordings,
        frames_per_recording=args.frames_per_recording,
        seed=args.seed,
        date=args.date,
        trip=args.trip,
        colour=args.colour,
    )
    total = len(spec.cultivars) * spec.recordings * spec.frames_per_recording
    start = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task("simulate", total=total, rate="")

        def tick(_frame) -> None:
            done = bar.tasks[0].completed + 1
            bar.update(task, advance=1, rate=f"{done / (time.perf_counter() - start):.2f} frames/s")

        summary = write_trip(args.out, spec, cfg.camera, cfg.annotation, on_frame=tick)
    elapsed = time.perf_counter() - start
    console.print(
        f"wrote {summary.frames} frames in {len(summary.recordings)} recordings to "
        f"{args.out} in {elapsed:.1f} s ({summary.frames / elapsed:.2f} frames/s)"
    )
    return 0


def cmd_sim_hardness(args: argparse.Namespace) -> int:
    from .sim.generate import simulate_recording
    from .sim.hardness import RULES, trivial_rule_counts
    from .sim.params import cultivar_names, site_names

    cfg = PipelineConfig.load(args.config, args.set)
    cultivars = _choices(args.cultivar, cultivar_names(), "cultivar")
    sites = _choices(args.site, site_names(), "site")
    per_rec = args.frames_per_recording
    n_rec = -(-args.frames // per_rec)
    results = {}
    with _progress() as bar:
        for cultivar in cultivars:
            task = bar.add_task(cultivar, total=n_rec * per_rec, rate="")

            def frames(cultivar=cultivar, task=task):
                for r in range(n_rec):
                    for f in simulate_recording(
                        args.seed,
                        cultivar,
                        sites[r % len(sites)],
                        r,
                        per_rec,
                        cfg.camera,
                        cfg.annotation,
                    ):
                        bar.update(task, advance=1)
                        yield f

            c = trivial_rule_counts(frames(), cfg.roi)
            results[cultivar] = {
                name: {
                    "precision": v.precision,
                    "recall": v.recall,
                    "f1": v.f1,
                    "tp": v.tp,
                    "fp": v.fp,
                    "fn": v.fn,
                }
                for name, v in c.items()
            }
    table = Table(
        title=f"Trivial rules inside the RoI ({n_rec * per_rec} frames per cultivar, seed {args.seed})"
    )
    table.add_column("cultivar")
    table.add_column("rule")
    for col in ("precision", "recall", "F1"):
        table.add_column(col, justify="right")
    worst = 0.0
    for cultivar, rules in results.items():
        for name in RULES:
            r = rules[name]
            worst = max(worst, r["f1"])
            table.add_row(
                cultivar, name, f"{r['precision']:.3f}", f"{r['recall']:.3f}", f"{r['f1']:.3f}"
            )
    Console().print(table)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(
            json.dumps(
                {
                    "seed": args.seed,
                    "frames_per_cultivar": n_rec * per_rec,
                    "limit_f1": args.limit,
                    "results": results,
                },
                indent=2,
            )
        )
    if worst > args.limit:
        console.print(
            f"[red]a trivial rule reaches F1 {worst:.3f} > {args.limit}: the scenes are too easy"
        )
        return 1
    console.print(f"every trivial rule stays at or below F1 {args.limit} (worst {worst:.3f})")
    return 0


def _ingest_options(args: argparse.Namespace, cfg: PipelineConfig):
    from dataclasses import replace

    from .ingest.recordings import IngestOptions

    ingest = replace(
        cfg.ingest,
        colour_topic=args.colour_topic or cfg.ingest.colour_topic,
        depth_topic=args.depth_topic or cfg.ingest.depth_topic,
        info_topic=args.info_topic or cfg.ingest.info_topic,
        pair_tolerance_ns=(
            round(args.pair_tolerance_ms * 1e6)
            if args.pair_tolerance_ms is not None
            else cfg.ingest.pair_tolerance_ns
        ),
    )
    return IngestOptions(
        ingest=ingest,
        annotations=args.annotations,
        cultivar=args.cultivar,
        site=args.site,
        trip=args.trip,
        date=args.date,
        robot=args.robot,
        strict=args.strict,
        workers=args.workers,
    )


def cmd_ingest(args: argparse.Namespace) -> int:
    from .ingest.recordings import expand_paths, ingest_paths
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    opts = _ingest_options(args, cfg)
    storage = Storage(args.storage)
    paths = expand_paths(args.paths)
    start = time.perf_counter()
    with _progress() as bar:
        overall = bar.add_task("recordings", total=len(paths), rate="")
        current = {"task": None, "t0": 0.0}

        def on_start(path: Path) -> None:
            current["task"] = bar.add_task(path.stem[:40], total=None, rate="")
            current["t0"] = time.perf_counter()

        def on_frames(done: int, total: int) -> None:
            rate = done / max(time.perf_counter() - current["t0"], 1e-9)
            bar.update(current["task"], completed=done, total=total, rate=f"{rate:.1f} frames/s")

        def on_done(s) -> None:
            bar.remove_task(current["task"])
            bar.update(overall, advance=1)

        summaries = ingest_paths(
            paths, storage, opts, on_start=on_start, progress=on_frames, on_done=on_done
        )
    elapsed = time.perf_counter() - start
    table = Table(title=f"ingest into {storage.root}")
    for col in (
        "recording",
        "cultivar/trip",
        "frames",
        "paired",
        "unpaired c/d",
        "skipped",
        "errors",
        "labelled",
        "status",
    ):
        table.add_column(col, justify="right" if col not in ("recording", "status") else "left")
    for s in summaries:
        table.add_row(
            s.recording,
            f"{s.cultivar}/{s.trip}" if s.cultivar else "-",
            str(s.frames),
            str(s.paired),
            f"{s.unpaired_colour}/{s.unpaired_depth}",
            str(s.skipped),
            str(s.errors),
            str(s.labelled),
            "[green]ok" if s.ok else "[red]failed",
        )
    out = Console()
    Console(width=max(out.width, 150)).print(table)
    for s in summaries:
        if s.damage:
            console.print(f"[yellow]{s.file}: {s.damage}", soft_wrap=True)
        if not s.ok:
            console.print(f"[red]failed:[/red] {s.error}", soft_wrap=True)
    frames = sum(s.frames for s in summaries)
    mb = sum(s.bytes for s in summaries) / 1e6
    failed = sum(not s.ok for s in summaries)
    console.print(
        f"{len(summaries)} recording(s), {failed} failed: {frames} frames written, "
        f"{sum(s.paired for s in summaries)} paired, "
        f"{sum(s.unpaired_colour + s.unpaired_depth for s in summaries)} unpaired messages, "
        f"{sum(s.skipped for s in summaries)} skipped, {sum(s.errors for s in summaries)} errors; "
        f"{elapsed:.1f} s ({frames / max(elapsed, 1e-9):.1f} frames/s, "
        f"{mb / max(elapsed, 1e-9):.1f} MB/s)",
        soft_wrap=True,
    )
    return 1 if failed else 0


def cmd_ingest_images(args: argparse.Namespace) -> int:
    from .annotations import LabelMapping
    from .ingest.images import ingest_images
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    annotation = cfg.annotation
    if args.margin is not None:
        from .config import AnnotationConfig

        annotation = AnnotationConfig(peduncle_margin_px=args.margin)
    mapping = LabelMapping(
        fruit=tuple(v.strip() for v in args.fruit.split(",") if v.strip()),
        peduncle=tuple(v.strip() for v in args.peduncle.split(",") if v.strip()),
        type_attribute=args.type_attribute,
    )
    storage = Storage(args.storage)
    with _progress() as bar:
        task = bar.add_task("images", total=None, rate="")
        s = ingest_images(
            args.dir,
            args.labels,
            storage,
            cultivar=args.cultivar,
            trip=args.trip,
            site=args.site,
            date=args.date,
            mapping=mapping,
            annotation=annotation,
            strict=args.strict,
            progress=lambda n, total: bar.update(task, completed=n, total=total),
        )
    console.print(
        f"{s.images} image(s) into {storage.root} ({s.cultivar}/{s.trip}): {s.labelled} labelled "
        f"({s.with_peduncle} with a peduncle, {s.peduncle_regions} peduncle region(s), "
        f"{s.pepper_boxes} pepper box(es)), {s.unlabelled} without labels, {s.errors} error(s) "
        f"in {s.seconds:.1f} s"
    )
    if s.ignored_regions:
        console.print(
            f"[yellow]ignored region types: {s.ignored_regions} (map them with "
            "--fruit / --peduncle)"
        )
    if s.missing_images:
        console.print(f"[yellow]labelled but not in {args.dir}: {', '.join(s.missing_images)}")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from .build import BuildError, build
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    storage = Storage(args.storage)
    start = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task("build", total=None, rate="")
        rois = {"n": 0}

        def on_start(frames: int) -> None:
            bar.update(task, total=frames)

        def on_frame(n_rois: int) -> None:
            rois["n"] += n_rois
            bar.update(
                task, advance=1, rate=f"{rois['n'] / (time.perf_counter() - start):.1f} RoIs/s"
            )

        try:
            s = build(
                storage,
                cfg,
                cultivar=args.cultivar,
                trip=args.trip,
                fruit_labels=args.fruit_labels,
                with_features=not args.no_features,
                forced_split=args.split,
                retrain_pepper=args.retrain_pepper,
                on_frame=on_frame,
                on_start=on_start,
            )
        except BuildError as exc:
            console.print(f"[red]error:[/red] {exc}")
            return 1
    for e in s.errors:
        console.print(f"[yellow]skipped: {e}", soft_wrap=True)
    rest = max(s.seconds - s.feature_seconds, 1e-9)
    console.print(
        f"built {s.parts_built} recording(s) ({s.parts_up_to_date} up to date, {s.parts_deleted} stale parts removed): "
        f"{s.frames} frames, {s.rois} RoIs ({s.rois_with_points} with points, {s.points} points), "
        f"{len(s.errors)} frame errors; pepper model {s.pepper_model}; {s.seconds:.1f} s "
        f"({s.rois / rest:.1f} RoIs/s without features"
        + (f", FPFH {s.points / s.feature_seconds:.0f} points/s" if s.feature_seconds else "")
        + ")"
    )
    return 0


class BarProgress:
    """Training progress on a rich progress bar: stages and the running loss as its text,
    epochs as lines above it."""

    def __init__(self, bar: Progress, kind: str) -> None:
        self.bar, self.loss = bar, None
        self.task = bar.add_task(f"train {kind}", total=None, rate="")

    def stage(self, text: str) -> None:
        self.bar.update(self.task, rate=text)

    def start(self, steps: int) -> None:
        self.bar.update(self.task, total=steps)

    def step(self, epoch: int, loss: float) -> None:
        prev = self.loss  # a running mean of the step losses
        self.loss = loss if prev is None else 0.9 * prev + 0.1 * loss
        self.bar.update(self.task, advance=1, rate=f"epoch {epoch + 1} loss {self.loss:.4f}")

    def epoch(self, log) -> None:  # noqa: ANN001 - engine.EpochLog
        v = log.validation
        val = (
            f"validation F1 {v['f1']:.3f} (P {v['precision']:.3f} R {v['recall']:.3f}"
            f", AP {v['ap']:.3f})"
            if v
            else "no validation data"
        )
        self.bar.console.print(
            f"epoch {log.epoch + 1}: train loss {log.train_loss:.4f}, {val}, "
            f"{log.seconds:.1f} s" + (" [green]best" if log.best else "")
        )


def cmd_train(args: argparse.Namespace) -> int:
    from . import detectors
    from .storage import Storage
    from .train import train
    from .training_data import TrainError, TrainRequest

    cfg = PipelineConfig.load(args.config, args.set)
    storage = Storage(args.storage)
    request = TrainRequest(args.cultivar, args.train_frames, args.epochs, args.seed)
    start = time.perf_counter()
    try:
        with _progress() as bar:
            r = train(args.model, storage, cfg, request, BarProgress(bar, args.model))
    except TrainError as exc:
        console.print(f"[red]error:[/red] {exc}")
        return 1
    v = r.validation
    headline = (
        f"validation F1 {v['f1']:.3f} (precision {v['precision']:.3f}, recall {v['recall']:.3f}, "
        f"threshold {v['threshold']:.4g}, AP {v['ap']:.3f}; {v['positives']} peduncle / "
        f"{v['negatives']} other labelled {detectors.get(r.kind).scores})"
        if v and v.get("threshold") is not None
        else "no validation data (no validation recording with peduncle labels)"
    )
    console.print(
        f"trained {r.ref} on {r.train_frames} frame(s) ({r.train_items} {r.items}) in "
        f"{time.perf_counter() - start:.1f} s: {headline}\nartefact: {r.path}",
        soft_wrap=True,
    )
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    import pyarrow.compute as pc

    from .detect import DetectError, detect
    from .export import export_ply, export_trip, mcap_path, ply_folder
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    storage = Storage(args.storage)
    start = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task("detect", total=None, rate="")

        def on_roi(done: int, total: int) -> None:
            bar.update(
                task,
                advance=1,
                rate=f"{bar.tasks[0].completed / (time.perf_counter() - start):.1f} RoIs/s",
            )

        try:
            s = detect(
                storage, args.model, cfg, cultivar=args.cultivar, trip=args.trip, on_roi=on_roi
            )
        except DetectError as exc:
            console.print(f"[red]error:[/red] {exc}")
            return 1
    for e in s.errors:
        console.print(f"[yellow]skipped: {e}", soft_wrap=True)
    console.print(
        f"detected with {s.model}: {s.parts_built} recording(s) ({s.parts_up_to_date} up to date), "
        f"{s.rois} RoIs, {s.poses} cutting poses, {s.points} points scored at {s.points_per_s:,.0f} points/s; "
        f"filter {s.rois / max(s.filter_seconds, 1e-9):.1f} RoIs/s at {cfg.filter.threshold_grid_size} thresholds"
    )
    name = s.model.split("@")[0]
    dets = storage.read("detections", columns=["trip"], filter=pc.field("model") == name)
    trips = sorted(set(dets.column(0).to_pylist()))
    for trip in [args.trip] if args.trip else trips:
        if not args.no_export:
            n = export_trip(storage, trip, name)
            console.print(f"Foxglove: {storage.location(mcap_path(storage, trip, name))} ({n} frames)")
        if args.ply:
            n = export_ply(storage, trip, name)
            console.print(f"PLY: {n} files in {storage.location(ply_folder(storage, trip, name))}")
    return 0 if not s.errors else 1


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluation import EvaluationError, evaluate, ingest_ground_truth
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    storage = Storage(args.storage)
    try:
        if args.ground_truth:
            n = ingest_ground_truth(storage, args.ground_truth)
            console.print(f"ground truth: {n} frames from {args.ground_truth}")
        rows = evaluate(storage, cfg, trip=args.trip, model=args.model)
    except EvaluationError as exc:
        console.print(f"[red]error:[/red] {exc}")
        return 1
    table = Table(title=f"metrics ({cfg.evaluation.split} split)")
    for col in (
        "trip",
        "model",
        "cultivar",
        "F1 raw",
        "F1 filtered",
        "AP filtered",
        "cut",
        "heuristic cut",
    ):
        table.add_column(col)

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    for r in rows:
        table.add_row(
            r["trip"],
            r["model"],
            r["cultivar"],
            f(r["raw_best_f1"] if r["point_rois"] else r["pixel_best_f1"]),
            f(r["filtered_best_f1"]),
            f(r["filtered_ap"]),
            f(r["pose_cut_success_rate"]),
            f(r["heuristic_cut_success_rate"]),
        )
    console.print(table)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from .report import ReportError, write_reports
    from .storage import Storage

    cfg = PipelineConfig.load(args.config, args.set)
    try:
        paths = write_reports(Storage(args.storage), cfg, args.trip)
    except ReportError as exc:
        console.print(f"[red]error:[/red] {exc}")
        return 1
    for p in [*paths.html, paths.summary_json, paths.csv]:
        console.print(f"wrote {p}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    # offline machines: no telemetry attempts (logged as errors), unless the user asks for them
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    # the flows live outside the package (they are the Prefect wiring); imported only here
    from peduncle_flows.field_trip import field_trip_flow, reprocess_cultivar_flow

    cfg = PipelineConfig.load(args.config, args.set).to_dict()
    runner = {
        "task_runner": args.task_runner,
        "dask_address": args.dask_address,
        "dask_workers": args.dask_workers,
    }
    if args.flow == "field-trip":
        result = field_trip_flow(
            inbox=args.inbox,
            paths=args.paths or None,
            storage=args.storage,
            trip=args.trip,
            split=args.split,
            train=args.train,
            models=args.models,
            train_frames=args.train_frames,
            seed=args.seed,
            config=cfg,
            **runner,
        )
    else:
        result = reprocess_cultivar_flow(
            cultivar=args.cultivar,
            storage=args.storage,
            retrain=args.retrain,
            models=args.models,
            seed=args.seed,
            config=cfg,
            **runner,
        )
    for trip, html in result["reports"].items():
        console.print(f"[bold]reports for {trip}:[/bold]")
        for path in html:
            console.print(f"  {path}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from peduncle_benchmarks.__main__ import main as bench_main

    argv = (["--quick"] if args.quick else []) + [a for n in args.only for a in ("--only", n)]
    return bench_main(argv + (["--out", args.out] if args.out else []))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="peduncle", description=__doc__)
    p.add_argument("--config", help="pipeline config (TOML)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one config value (repeatable)",
    )
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser(
        "simulate",
        help="write a synthetic field trip (MCAP recordings + annotations + ground truth)",
    )
    s.add_argument("out", type=Path)
    s.add_argument("--cultivar", default="all", help="ducati, mercuno, a comma list, or all")
    s.add_argument(
        "--site", default="all", help="cleveland, giru, a comma list, or all (taken in turn)"
    )
    s.add_argument("--recordings", type=int, default=2, help="recordings per cultivar")
    s.add_argument("--frames-per-recording", type=int, default=5)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--date", default="2026-03-02", help="trip date (YYYY-MM-DD)")
    s.add_argument("--trip", help="trip name (default: the date)")
    s.add_argument("--colour", choices=("raw", "jpeg"), default="raw")
    s.set_defaults(func=cmd_simulate)

    h = sub.add_parser(
        "sim-hardness", help="F1 of trivial rules on simulated frames (must stay low)"
    )
    h.add_argument("--cultivar", default="all")
    h.add_argument("--site", default="all")
    h.add_argument("--frames", type=int, default=50, help="frames per cultivar")
    h.add_argument("--frames-per-recording", type=int, default=5)
    h.add_argument("--seed", type=int, default=12345)
    h.add_argument("--limit", type=float, default=0.35)
    h.add_argument("--json", help="write the figures here")
    h.set_defaults(func=cmd_sim_hardness)

    i = sub.add_parser("ingest", help="field recordings (MCAP) into the frames dataset")
    i.add_argument("paths", nargs="+", metavar="PATH", help=".mcap files or directories of them")
    i.add_argument("--annotations", help="annotation masks: DIR/<recording stem>/<stamp_ns>.png")
    i.add_argument("--cultivar", help="override the recordings' field_trip metadata")
    i.add_argument("--site")
    i.add_argument("--trip")
    i.add_argument("--date", help="trip date (the trip name when there is no trip)")
    i.add_argument("--robot")
    i.add_argument(
        "--storage", help="storage root: path or URL (default $PEDUNCLE_STORAGE, else storage/)"
    )
    i.add_argument(
        "--strict",
        action="store_true",
        help="any problem fails the recording, which then writes nothing",
    )
    i.add_argument("--colour-topic", help="colour topic (default: robot names, else by schema)")
    i.add_argument("--depth-topic")
    i.add_argument("--info-topic", help="camera calibration topic")
    i.add_argument(
        "--pair-tolerance-ms",
        type=float,
        help="colour/depth stamp pairing tolerance (default 20 ms)",
    )
    i.add_argument("--workers", type=int, default=0, help="encoder threads (default: cores)")
    i.set_defaults(func=cmd_ingest)

    g = sub.add_parser(
        "ingest-images", help="colour images with VIA/COCO polygon labels into the frames dataset"
    )
    g.add_argument("dir", type=Path, metavar="DIR")
    g.add_argument(
        "--labels", required=True, type=Path, help="VIA CSV, VIA JSON or COCO JSON polygons"
    )
    g.add_argument("--cultivar", required=True)
    g.add_argument("--trip", required=True)
    g.add_argument("--site")
    g.add_argument("--date")
    g.add_argument("--storage")
    g.add_argument("--strict", action="store_true")
    g.add_argument(
        "--fruit",
        default="fruit",
        help="region types (VIA attribute / COCO category) meaning fruit, comma list",
    )
    g.add_argument("--peduncle", default="peduncle", help="region types meaning peduncle")
    g.add_argument("--type-attribute", default="Type", help="VIA region attribute with the type")
    g.add_argument(
        "--margin",
        type=int,
        help="unlabelled ring around peduncles, px (default annotation.peduncle_margin_px)",
    )
    g.set_defaults(func=cmd_ingest_images)

    b = sub.add_parser(
        "build", help="frames -> pepper detection, RoIs and labelled points (incremental)"
    )
    b.add_argument("--cultivar")
    b.add_argument("--trip")
    b.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    b.add_argument(
        "--fruit-labels",
        help="simulator ground_truth/ directory: fruit pixels to train the pepper model",
    )
    b.add_argument(
        "--retrain-pepper", action="store_true", help="train a new pepper model even if one exists"
    )
    b.add_argument("--no-features", action="store_true", help="skip the normals/FPFH cache")
    b.add_argument(
        "--split",
        choices=("train", "validation", "test"),
        help="put new recordings in this split (a held-out trip)",
    )
    b.set_defaults(func=cmd_build)

    d = sub.add_parser(
        "detect", help="score RoIs with a trained model, filter, cutting pose (incremental)"
    )
    d.add_argument(
        "--model", required=True, help="NAME or NAME@VERSION, e.g. miniinception-all-41f"
    )
    d.add_argument("--cultivar")
    d.add_argument("--trip")
    d.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    d.add_argument("--no-export", action="store_true", help="skip the Foxglove MCAP per trip")
    d.add_argument(
        "--ply", action="store_true", help="also write a PLY of each RoI's final cluster"
    )
    d.set_defaults(func=cmd_detect)

    t = sub.add_parser("train", help="train a detector on rois/points")
    t.add_argument("--model", required=True, choices=detectors.kinds(), help="the detector kind")
    t.add_argument(
        "--cultivar", default="all", help="a cultivar in storage, or all (one model for every one)"
    )
    t.add_argument(
        "--train-frames",
        type=int,
        help="train on N annotated training frames, seeded (41 / 74: the paper's two CNNs)",
    )
    t.add_argument("--epochs", type=int, help="MiniInception epochs (default miniinception.epochs)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    t.set_defaults(func=cmd_train)

    ev = sub.add_parser(
        "evaluate", help="PR curves, F1, AP, pose errors and cut success -> metrics dataset"
    )
    ev.add_argument("--trip")
    ev.add_argument("--model", help="a model name (default: every model detected with)")
    ev.add_argument("--ground-truth", help="a simulated trip's ground_truth/ folder to read first")
    ev.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    ev.set_defaults(func=cmd_evaluate)

    rp = sub.add_parser("report", help="HTML reports, summary.json and CSV for one trip")
    rp.add_argument("--trip", required=True)
    rp.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    rp.set_defaults(func=cmd_report)

    run = sub.add_parser("run", help="run a Prefect flow: field-trip or reprocess-cultivar")
    flows = run.add_subparsers(dest="flow", required=True)
    ft = flows.add_parser(
        "field-trip",
        help="new recordings -> ingest -> build -> train (if needed) -> detect -> evaluate -> report",
    )
    ft.add_argument(
        "--inbox", help="a field trip folder (recordings/, annotations/, ground_truth/)"
    )
    ft.add_argument("paths", nargs="*", help="recordings (files or folders), besides the inbox")
    ft.add_argument("--trip", help="trip name (default: from each recording's metadata)")
    ft.add_argument("--split", help="put the new recordings in this split (test: a held-out trip)")
    ft.add_argument("--train", action="store_true", help="retrain even if models exist")
    ft.add_argument(
        "--train-frames",
        type=int,
        nargs="*",
        help="also train size variants on N frames (e.g. 41 74)",
    )
    rc = flows.add_parser(
        "reprocess-cultivar", help="one cultivar from its frames onward (optionally retrain)"
    )
    rc.add_argument("--cultivar", required=True, help="a cultivar in storage")
    rc.add_argument("--retrain", action="store_true", help="retrain the cultivar's own models")
    for f in (ft, rc):
        f.add_argument(
            "--models",
            nargs="*",
            choices=detectors.kinds(),
            help=f"detector kinds (default: {' '.join(detectors.default_kinds())})",
        )
        f.add_argument("--seed", type=int, default=0)
        f.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
        f.add_argument("--task-runner", choices=("local", "dask"), default="local")
        f.add_argument("--dask-address", help="a Dask scheduler (tcp://host:8786)")
        f.add_argument(
            "--dask-workers", type=int, default=2, help="local cluster size without an address"
        )
    run.set_defaults(func=cmd_run)

    bn = sub.add_parser("bench", help="run the benchmarks, write bench-results/latest.json")
    bn.add_argument("--quick", action="store_true", help="small sizes (what CI runs)")
    bn.add_argument("--only", action="append", default=[], metavar="NAME")
    bn.add_argument("--out", help="results JSON (default bench-results/latest.json)")
    bn.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
