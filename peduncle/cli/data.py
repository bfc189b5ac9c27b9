"""Recordings and images into the datasets: `peduncle ingest`, `peduncle ingest-images` and
`peduncle build`."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path, PurePath
from typing import TYPE_CHECKING

from rich.table import Table

from ..config import PipelineConfig
from . import options
from .console import ExitCode, console, emit, out, plain, print_error, print_table, progress

if TYPE_CHECKING:
    from ..build import BuildSummary
    from ..ingest.images import ImagesSummary
    from ..ingest.recordings import IngestOptions, IngestSummary

INGEST_COLUMNS = (
    "recording",
    "cultivar/trip",
    "frames",
    "paired",
    "unpaired c/d",
    "skipped",
    "errors",
    "labelled",
    "status",
)


def ingest_options(args: argparse.Namespace, cfg: PipelineConfig) -> IngestOptions:
    """`peduncle ingest`'s options over the config's `ingest` section."""
    from dataclasses import replace

    from ..ingest.recordings import IngestOptions

    ingest = replace(
        cfg.ingest,
        colour_topic=args.colour_topic or cfg.ingest.colour_topic,
        depth_topic=args.depth_topic or cfg.ingest.depth_topic,
        info_topic=args.info_topic or cfg.ingest.info_topic,
        pair_tolerance_ms=(
            args.pair_tolerance_ms
            if args.pair_tolerance_ms is not None
            else cfg.ingest.pair_tolerance_ms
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
    from ..ingest.annotation_folders import unread_annotations
    from ..ingest.plan import check_annotations
    from ..ingest.recordings import (
        expand_paths,
        ingest_paths,
        recording_stem,
        stray_annotation_folders,
    )
    from ..names import shown_path

    check_annotations(args.annotations, "--annotations")  # exit 2, before anything is written
    cfg = options.config(args)
    opts = ingest_options(args, cfg)
    storage = options.storage(args)
    paths = expand_paths(args.paths)
    start = time.perf_counter()
    with progress() as bar:
        overall = bar.add_task("recordings", total=len(paths), rate="")
        current = {"task": None, "t0": 0.0}

        def on_start(path: Path) -> None:
            current["task"] = bar.add_task(plain(path.stem[:40]), total=None, rate="")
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
    stems = [recording_stem(shown_path(p)) for p in paths]
    strays = stray_annotation_folders(args.annotations, stems, storage)
    print_ingest(summaries, storage.root, elapsed, strays)
    # a folder one level off (the trip folder) or empty: once "0 labelled" unsaid, exit 0
    unread = unread_annotations(args.annotations, stems)
    if unread:
        console.print(f"[yellow]{plain(unread)}", soft_wrap=True)
    label_problems = sum(s.label_problems for s in summaries)
    emit(
        args,
        {
            "storage": storage.root,
            "recordings": [s.to_dict() for s in summaries],
            "failed": sum(s.failed for s in summaries),
            "frames": sum(s.frames for s in summaries),
            "label_problems": label_problems,
            "annotation_folders_unmatched": [shown_path(f) for f in strays],
            "annotations_unread": unread,
            "seconds": elapsed,
        },
    )
    # as ingest-images: a label that could not be used is an input that failed
    failed = any(s.failed for s in summaries) or label_problems
    return ExitCode.SOME_FAILED if failed else ExitCode.DONE


def _some(items: list[str], total: int) -> str:
    """A few of `items` (paths, reasons), and how many more there are of `total`."""
    more = total - len(items[:SHOWN])
    return "; ".join(plain(i) for i in items[:SHOWN]) + (f" (and {more} more)" if more > 0 else "")


SHOWN = 3  # examples per warning line


def print_ingest(
    summaries: list[IngestSummary], root: str, elapsed: float, strays: list[str] = ()
) -> None:
    """The recordings' table (stdout); their damage, failures, label problems, unmatched masks
    and what a re-ingest did to the stored frames; annotation folders matching no recording;
    the totals line."""
    table = Table(title=f"ingest into {root}")
    for col in INGEST_COLUMNS:
        table.add_column(col, justify="right" if col not in ("recording", "status") else "left")
    for s in summaries:
        table.add_row(
            plain(s.recording),
            f"{s.cultivar}/{s.trip}" if s.cultivar else "-",
            str(s.frames),
            str(s.paired),
            f"{s.unpaired_colour}/{s.unpaired_depth}",
            str(s.skipped),
            str(s.errors),
            str(s.labelled),
            {"ok": "[green]ok", "failed": "[red]failed"}.get(s.status, f"[yellow]{s.status}"),
        )
    print_table(table, min_width=150)
    for s in summaries:
        if s.damage:
            console.print(f"[yellow]{plain(s.file)}: {plain(s.damage)}", soft_wrap=True)
        if s.failed:
            console.print(f"[red]failed:[/red] {plain(s.error)}", soft_wrap=True)
        elif not s.ok:
            console.print(f"[yellow]{s.status}:[/yellow] {plain(s.error)}", soft_wrap=True)
        if s.label_problems:
            console.print(
                f"[yellow]{plain(s.file)}: {s.label_problems} label problem(s), those frames "
                f"written without labels (ingest_errors): "
                f"{_some(s.label_problem_reasons, s.label_problems)}",
                soft_wrap=True,
            )
        if s.annotations_unmatched:
            console.print(
                f"[yellow]{plain(s.file)}: {s.annotations_unmatched} annotation mask(s) match no "
                f"frame: {_some(s.annotations_unmatched_files, s.annotations_unmatched)}",
                soft_wrap=True,
            )
        if s.annotations_skipped:
            console.print(
                f"[yellow]{plain(s.file)}: {s.annotations_skipped} annotation mask(s) not used: "
                "their frames were skipped as damaged (ingest_errors): "
                + _some(
                    [f"{p} (frame {PurePath(p).stem})" for p in s.annotations_skipped_files],
                    s.annotations_skipped,
                ),
                soft_wrap=True,
            )
        if s.labels_dropped:
            console.print(
                f"[yellow]{plain(s.recording)}: {s.labels_dropped} labelled frame(s) of the "
                "replaced bytes are not in these bytes (or their colour differs): unlabelled "
                "now; give --annotations to label them",
                soft_wrap=True,
            )
        if s.labels_removed:
            console.print(
                f"[yellow]{plain(s.recording)}: {s.labels_removed} labelled frame(s) have no mask "
                "in the annotation folder: unlabelled now, as the folder says",
                soft_wrap=True,
            )
        for note in s.notes:
            console.print(f"[cyan]{plain(s.recording)}:[/cyan] {plain(note)}", soft_wrap=True)
    if strays:
        console.print(
            f"[yellow]{len(strays)} annotation folder(s) match no recording (of this ingest or "
            f"stored), their masks label nothing: {_some(list(strays), len(strays))}",
            soft_wrap=True,
        )
    frames = sum(s.frames for s in summaries)
    mb = sum(s.bytes for s in summaries) / 1e6
    failed = sum(s.failed for s in summaries)
    repeated = sum(s.status == "duplicate" for s in summaries)
    label_problems = sum(s.label_problems for s in summaries)
    kept = sum(s.labels_kept for s in summaries)
    out.print(
        f"{len(summaries)} recording(s), {failed} failed"
        + (f", {repeated} duplicate(s) not ingested again" if repeated else "")
        + f": {frames} frames written, "
        f"{sum(s.paired for s in summaries)} paired, "
        f"{sum(s.unpaired_colour + s.unpaired_depth for s in summaries)} unpaired messages, "
        f"{sum(s.skipped for s in summaries)} skipped, {sum(s.errors for s in summaries)} errors"
        + (f", {label_problems} label problem(s)" if label_problems else "")
        + f"; {sum(s.labelled for s in summaries)} labelled"
        + (f" ({kept} kept from the stored frames)" if kept else "")
        + f"; {elapsed:.1f} s ({frames / max(elapsed, 1e-9):.1f} frames/s, "
        f"{mb / max(elapsed, 1e-9):.1f} MB/s)",
        soft_wrap=True,
    )


def cmd_ingest_images(args: argparse.Namespace) -> int:
    from ..annotations import LabelMapping
    from ..ingest.images import ingest_images

    cfg = options.config(args)
    annotation = cfg.annotation
    if args.margin is not None:
        from ..config import AnnotationConfig

        annotation = AnnotationConfig(peduncle_margin_px=args.margin)
    try:
        mapping = LabelMapping(
            fruit=options.comma_list(args.fruit),
            peduncle=options.comma_list(args.peduncle),
            type_attribute=args.type_attribute,
        )
    except ValueError as exc:
        print_error(exc)
        return ExitCode.BAD_INPUT
    storage = options.storage(args)
    with progress() as bar:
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
            max_pixels=cfg.ingest.max_image_pixels,
        )
    print_images(s, storage.root, args.dir)
    emit(args, {"storage": storage.root, **s.to_dict()})
    return ExitCode.SOME_FAILED if s.errors else ExitCode.DONE


def print_images(s: ImagesSummary, root: str, directory: Path) -> None:
    out.print(
        f"{s.images} image(s) into {root} ({s.cultivar}/{s.trip}): {s.labelled} labelled "
        f"({s.with_peduncle} with a peduncle, {s.peduncle_regions} peduncle region(s), "
        f"{s.pepper_boxes} pepper box(es)), {s.unlabelled} without labels, {s.errors} error(s) "
        f"in {s.seconds:.1f} s"
    )
    for reason in s.error_reasons:  # once only "1 error(s)": which image, and why?
        console.print(f"[yellow]{plain(reason)}", soft_wrap=True)
    if s.errors > len(s.error_reasons):
        console.print(f"[yellow]... {s.errors - len(s.error_reasons)} more in ingest_errors")
    if s.ignored_regions:
        console.print(
            f"[yellow]ignored region types: {s.ignored_regions} (map them with "
            "--fruit / --peduncle)"
        )
    if s.empty_regions:  # once counted in the summary only
        console.print(
            f"[yellow]{s.empty_regions} fruit or peduncle region(s) draw no pixel of their image "
            "(no width, height or area): not used"
        )
    if s.missing_images:
        missing = plain(", ".join(s.missing_images))
        console.print(f"[yellow]labelled but not in {plain(directory)}: {missing}")
    if s.labels_kept:
        console.print(
            f"kept the stored labels of {len(s.labels_kept)} image(s) the labels file does not "
            f"name ({_some(s.labels_kept, len(s.labels_kept))})",
            soft_wrap=True,
        )
    if s.subfolders_not_read:
        console.print(
            "[yellow]images in subfolders are not read (one folder, one labels file): "
            f"{_some([f'{d}/' for d in s.subfolders_not_read], len(s.subfolders_not_read))}; "
            "ingest each folder with its labels",
            soft_wrap=True,
        )
    if s.moved:
        console.print(
            f"[yellow]{len(s.moved)} image(s) were stored under another cultivar or trip and "
            f"move here: {_some(s.moved, len(s.moved))}",
            soft_wrap=True,
        )
    if s.replaced:
        console.print(
            f"replaces the earlier bytes of {len(s.replaced)} image(s) of the same name "
            f"({_some(s.replaced, len(s.replaced))})",
            soft_wrap=True,
        )


def cmd_build(args: argparse.Namespace) -> int:
    from ..build import BuildError, build
    from ..names import check_directory

    if args.fruit_labels is not None:  # exit 2 naming the option, before anything is written
        check_directory(args.fruit_labels, "--fruit-labels")
    cfg = options.config(args)
    storage = options.storage(args)
    start = time.perf_counter()
    with progress() as bar:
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
            print_error(exc)
            return ExitCode.SOME_FAILED
    print_build(s)
    emit(args, {"storage": storage.root, **dataclasses.asdict(s)})
    return ExitCode.SOME_FAILED if s.errors else ExitCode.DONE


def print_build(s: BuildSummary) -> None:
    for e in s.errors:
        console.print(f"[yellow]skipped: {plain(e)}", soft_wrap=True)
    for w in s.warnings:
        console.print(f"[yellow]{plain(w)}", soft_wrap=True)
    rest = max(s.seconds - s.feature_seconds, 1e-9)
    out.print(
        f"built {s.parts_built} recording(s) ({s.parts_up_to_date} up to date, {s.parts_deleted} stale parts removed): "
        f"{s.frames} frames, {s.rois} RoIs ({s.rois_with_points} with points, {s.points} points), "
        f"{len(s.errors)} frame errors; pepper model {s.pepper_model}; {s.seconds:.1f} s "
        f"({s.rois / rest:.1f} RoIs/s without features"
        + (f", FPFH {s.points / s.feature_seconds:.0f} points/s" if s.feature_seconds else "")
        + ")"
    )
