"""Results: `peduncle evaluate` (the metrics dataset and its table) and `peduncle report`."""

from __future__ import annotations

import argparse
import dataclasses

from rich.table import Table

from . import options
from .console import ExitCode, console, emit, out, plain, print_error, print_table

METRICS_COLUMNS = (
    "trip",
    "model",
    "cultivar",
    "F1 raw",
    "F1 filtered",
    "AP filtered",
    "cut",
    "heuristic cut",
)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from ..evaluation import EvaluationError, evaluate, ingest_ground_truth
    from ..names import check_directory

    if args.ground_truth is not None:  # exit 2 naming the option (was 1: "no Parquet files")
        check_directory(args.ground_truth, "--ground-truth")
    cfg = options.config(args)
    storage = options.storage(args)
    options.check_known(storage, args)
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(text)
        console.print(f"[yellow]{plain(text)}", soft_wrap=True)

    if args.model is not None:  # a typo: exit 2 naming the models, before anything is written
        from ..catalog import detector_names
        from ..datasets import DETECTIONS

        known = set(detector_names(storage))
        if storage.keys(DETECTIONS):  # a deleted model's detections are still evaluated
            known |= set(storage.read(DETECTIONS, columns=["model"]).column(0).to_pylist())
        if args.model not in known:
            raise ValueError(
                f"no model {args.model!r} in {storage.root} (models: "
                f"{', '.join(sorted(known)) or 'none'})"
            )
    try:
        if args.ground_truth:
            try:
                n = ingest_ground_truth(
                    storage, args.ground_truth, cfg, trip=args.trip, on_warning=warn
                )
            except EvaluationError as exc:  # no truth files there, or unreadable: bad input
                raise ValueError(str(exc)) from None
            console.print(f"ground truth: {n} frames from {args.ground_truth}")
            if not n:  # a folder of another trip, or of one not ingested yet
                console.print(
                    f"[yellow]the ground truth in {plain(args.ground_truth)} matches no stored "
                    "frame (another trip's, or one not ingested yet): what was stored before "
                    "is used",
                    soft_wrap=True,
                )
        rows = evaluate(
            storage,
            cfg,
            trip=args.trip,
            model=args.model,
            on_warning=warn,
        )
    except EvaluationError as exc:
        print_error(exc)
        return ExitCode.SOME_FAILED
    split = cfg.evaluation.split
    # the warnings too: a script reading --json once saw none of them (sweep 5, K5)
    emit(args, {"storage": storage.root, "split": split, "metrics": rows, "warnings": warnings})
    if not rows:  # once an empty table and exit 0, as if there had been figures to give
        console.print(
            f"nothing to evaluate: no detections of the {split} split"
            + (f" in trip {plain(args.trip)}" if args.trip else "")
            + " (every recording is in another split; a held-out trip is built with --split "
            "test; --set evaluation.split=all scores every split, optimistically)"
        )
        return ExitCode.NOTHING_TO_DO
    print_table(metrics_table(rows, split))
    return ExitCode.DONE


def _figure(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def metrics_table(rows: list[dict], split: str) -> Table:
    """One line per metrics row: raw F1 (pixel-wise for colour-only RoIs), filtered F1 and AP,
    cut success of the pose and of the old heuristic."""
    table = Table(title=f"metrics ({split} split)")
    for col in METRICS_COLUMNS:
        table.add_column(col)
    for r in rows:
        table.add_row(
            r["trip"],
            r["model"],
            r["cultivar"],
            _figure(r["raw_best_f1"] if r["point_rois"] else r["pixel_best_f1"]),
            _figure(r["filtered_best_f1"]),
            _figure(r["filtered_ap"]),
            _figure(r["pose_cut_success_rate"]),
            _figure(r["heuristic_cut_success_rate"]),
        )
    return table


def cmd_report(args: argparse.Namespace) -> int:
    from .. import fieldtrip
    from ..report import ReportError, is_unlabelled, write_reports, write_unlabelled_reports

    cfg = options.config(args)
    storage = options.storage(args)
    if fieldtrip.left_behind(storage, args.trip):  # its recordings were ingested elsewhere
        retired = fieldtrip.retire_trip(storage, cfg, args.trip)
        console.print(
            f"[yellow]trip {plain(args.trip)} has no recordings any more (ingested into other "
            f"trips since): removed its figures ({retired.metrics_parts} metrics part(s)) and "
            f"{len(retired.files)} report and export file(s)",
            soft_wrap=True,
        )
        emit(args, {"storage": storage.root, "trip": args.trip, "retired": list(retired.files)})
        return ExitCode.DONE
    options.check_known(storage, args)
    try:
        if is_unlabelled(storage, args.trip):
            console.print(f"trip {args.trip} has no annotations yet: a detections-only report")
            paths = write_unlabelled_reports(storage, args.trip)
        else:
            paths = write_reports(storage, cfg, args.trip)
    except ReportError as exc:
        print_error(exc)
        return ExitCode.SOME_FAILED
    for p in [*paths.html, paths.summary_json, paths.csv, paths.index, *paths.trends]:
        if p:
            out.print(f"wrote {p}")
    for w in paths.warnings:
        console.print(f"[yellow]{plain(w)}", soft_wrap=True)
    emit(args, {"storage": storage.root, "trip": args.trip, **dataclasses.asdict(paths)})
    return ExitCode.DONE
