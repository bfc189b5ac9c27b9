"""Detectors: `peduncle train` and `peduncle detect` (with its Foxglove MCAP / PLY exports)."""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import TYPE_CHECKING

from rich.progress import Progress

from . import options
from .console import ExitCode, console, emit, out, plain, print_error, progress, saved

if TYPE_CHECKING:
    from ..config import PipelineConfig
    from ..detect import DetectSummary
    from ..train import TrainResult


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


def trip_weight(text: str) -> tuple[str, float]:
    """``--trip-weight TRIP=W`` -> (TRIP, W): W a finite number >= 0."""
    trip, sep, weight = text.rpartition("=")
    try:
        value = float(weight)
    except ValueError:
        value = float("nan")
    if not (sep and trip) or not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give TRIP=W, W a finite number >= 0 (e.g. 2026-03-09=2)"
        )
    return trip, value


def cmd_train(args: argparse.Namespace) -> int:
    from ..train import train
    from ..training_data import TrainError, TrainRequest

    cfg = options.config(args)
    storage = options.storage(args)
    options.check_known(storage, args)
    # a bad value (freeze < 0, a trip weighted twice, --freeze without --init-from) or a
    # missing or wrong parent raises ValueError: main's exit 2
    request = TrainRequest(
        args.cultivar,
        args.train_frames,
        args.epochs,
        args.seed,
        init_from=args.init_from,
        freeze=args.freeze,
        lr_scale=args.lr_scale,
        trip_weights=tuple(args.trip_weight or ()),
    )
    start = time.perf_counter()
    try:
        with progress() as bar:
            r = train(args.model, storage, cfg, request, BarProgress(bar, args.model))
            saved(f"model {r.ref}")
    except TrainError as exc:
        print_error(exc)
        return ExitCode.SOME_FAILED
    print_trained(r, time.perf_counter() - start)
    for w in r.warnings:
        console.print(f"[yellow]{plain(w)}", soft_wrap=True)
    emit(args, {"storage": storage.root, "ref": r.ref, **dataclasses.asdict(r)})
    return ExitCode.DONE


def validation_headline(r: TrainResult) -> str:
    """The validation figures of a trained model, in a sentence."""
    from .. import detectors

    v = r.validation
    if not (v and v.get("threshold") is not None):
        return "no validation data (no validation recording with peduncle labels)"
    return (
        f"validation F1 {v['f1']:.3f} (precision {v['precision']:.3f}, recall {v['recall']:.3f}, "
        f"threshold {v['threshold']:.4g}, AP {v['ap']:.3f}; {v['positives']} peduncle / "
        f"{v['negatives']} other labelled {detectors.get(r.kind).scores})"
        + (
            f"; after the filter F1 {v['filtered_f1']:.3f} at threshold "
            f"{v['filtered_threshold']:.3g}"
            if v.get("filtered_threshold") is not None
            else ""
        )
    )


def print_trained(r: TrainResult, seconds: float) -> None:
    parent = r.details.get("init_from")
    tuned = ""
    if parent:
        frozen = r.details.get("frozen") or []
        tuned = f" (fine-tuned from {parent}" + (
            f", {', '.join(frozen)} frozen)" if frozen else ")"
        )
    out.print(
        f"trained {r.ref}{tuned} on {r.train_frames} frame(s) ({r.train_items} {r.items}) in "
        f"{seconds:.1f} s: {validation_headline(r)}\nartefact: {r.path}",
        soft_wrap=True,
    )


def cmd_detect(args: argparse.Namespace) -> int:
    from .. import detectors
    from ..detect import DetectError, detect
    from ..export import detected_trips, export_ply, export_trip, layout_path

    cfg = options.config(args)
    storage = options.storage(args)
    options.check_known(storage, args)
    start = time.perf_counter()
    with progress() as bar:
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
            print_error(exc)  # an unknown model or version, or a malformed name, is bad input
            unknown = isinstance(exc.__cause__, (LookupError, detectors.ModelRefError))
            return ExitCode.BAD_INPUT if unknown else ExitCode.SOME_FAILED
    print_detected(s, cfg)
    name = s.model.split("@")[0]
    trips = detected_trips(storage, name)
    exports: dict[str, dict[str, str]] = {}
    for trip in [args.trip] if args.trip else trips:
        if not args.no_export:
            where, n = export_trip(storage, trip, name)
            out.print(f"Foxglove: {where} ({n} frames; layout {layout_path()})")
            exports.setdefault(trip, {})["foxglove"] = where
        if args.ply:
            where, n = export_ply(storage, trip, name)
            out.print(f"PLY: {n} files in {where}")
            exports.setdefault(trip, {})["ply"] = where
    emit(
        args,
        {
            "storage": storage.root,
            **dataclasses.asdict(s),
            "points_per_s": s.points_per_s,
            "exports": exports,
        },
    )
    return ExitCode.SOME_FAILED if s.errors else ExitCode.DONE


def print_detected(s: DetectSummary, cfg: PipelineConfig) -> None:
    for w in s.warnings:
        console.print(f"[yellow]{plain(w)}", soft_wrap=True)
    for e in s.errors:
        console.print(f"[yellow]skipped: {plain(e)}", soft_wrap=True)
    if s.recordings_without_depth:
        console.print(
            f"[yellow]{s.recordings_without_depth} recording(s) without depth (colour-only) "
            f"passed over: {plain(s.model)} scores 3D points; use a miniinception or colour-only "
            "model there",
            soft_wrap=True,
        )
    if s.without_depth:
        console.print(
            f"[yellow]{s.without_depth} RoI(s) without depth (colour-only frames) not scored: "
            f"{plain(s.model)} scores 3D points; use a miniinception or colour-only model there",
            soft_wrap=True,
        )
    if s.positives_without_roi:
        console.print(
            f"[yellow]{s.positives_without_roi} labelled peduncle pixel(s) in colour-only frames "
            "without any RoI (no fruit found or outlined there): false negatives",
            soft_wrap=True,
        )
    if s.damaged_rewritten:
        console.print(
            f"[yellow]{s.damaged_rewritten} damaged detections part(s) (not readable) of "
            f"{plain(s.model)} written again",
            soft_wrap=True,
        )
    if s.damaged_left:
        console.print(
            f"[yellow]{len(s.damaged_left)} detections part(s) still do not read (another "
            f"model's: detect with every model, or delete them): {plain(', '.join(s.damaged_left))}",
            soft_wrap=True,
        )
    out.print(
        f"detected with {s.model}: {s.parts_built} recording(s) ({s.parts_up_to_date} up to date), "
        f"{s.rois} RoIs, {s.poses} cutting poses, {s.points} points scored at {s.points_per_s:,.0f} points/s; "
        f"filter {s.rois / max(s.filter_seconds, 1e-9):.1f} RoIs/s at {cfg.filter.threshold_grid_size} thresholds"
    )


def cmd_domain_gap(args: argparse.Namespace) -> int:
    """`peduncle domain-gap`: a model on another domain's labelled colour frames (read-only)."""
    from ..domain_gap import DomainGapError, measure

    cfg = options.config(args)
    storage = options.storage(args)
    options.check_known(storage, args)
    try:
        with console.status(f"scoring {args.model} on trip {args.trip}"):
            g = measure(storage, args.model, args.trip, cfg)
    except DomainGapError as exc:
        print_error(exc)
        return ExitCode.BAD_INPUT

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    ci = f" [{f(g.f1_ci95[0])}, {f(g.f1_ci95[1])}]" if g.f1_ci95 else ""
    out.print(
        f"{plain(g.model)} on trip {plain(g.trip)}: {g.frames} frame(s), {g.rois} RoI(s), "
        f"{g.positives} labelled peduncle pixel(s)"
    )
    for w in g.warnings:
        console.print(f"[yellow]{plain(w)}", soft_wrap=True)
    if g.trained_on_trip:
        console.print(
            "[yellow]the model was trained on some of these frames: not a held-out figure"
        )
    chosen = "its validation threshold" if g.threshold_from_validation else "filter.threshold"
    out.print(
        f"  at {chosen} {f(g.threshold)}: F1 {f(g.f1)}{ci} "
        f"(precision {f(g.precision)}, recall {f(g.recall)})"
    )
    out.print(
        f"  best over the grid (optimistic): F1 {f(g.best_f1)} at {f(g.best_threshold)}, "
        f"AP {f(g.ap)}; every RoI pixel peduncle: F1 {f(g.baseline_f1)}"
    )
    for name, d in g.colour.items():
        out.print(
            f"  colour distance, {name.replace('_', ' ')} (JS, 0 same .. 1 disjoint): "
            f"hue {d['hue']:.3f}, saturation {d['saturation']:.3f}, value {d['value']:.3f}, "
            f"mean {d['mean']:.3f}"
        )
    emit(args, {"storage": storage.root, **g.to_dict()})
    return ExitCode.DONE
