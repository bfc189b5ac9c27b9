"""Orchestration: `peduncle run` (the Prefect flows) and `peduncle bench` (the benchmarks).

The flows and the benchmarks live outside the package (``peduncle_flows``,
``peduncle_benchmarks``) and bring Prefect with them: they are imported inside the commands only,
so the rest of the command line, and the ``peduncle`` package, never import Prefect.
"""

from __future__ import annotations

import argparse
import os

from . import options
from .console import console


def field_trip_plan(args: argparse.Namespace) -> list:
    """The trips `run field-trip` would process, checked before Prefect starts (a typo'd
    inbox fails here in a second, not after a server start and retries)."""
    from .. import fieldtrip

    trips = fieldtrip.find_trips(args.inbox, args.paths or None)
    if args.trip and len(trips) > 1:
        raise ValueError(
            f"--trip names one trip, but inbox {args.inbox} holds {len(trips)} trip folders "
            "(each folder names its own trip)"
        )
    storage = options.storage(args)
    return [fieldtrip.plan_trip(storage, t) for t in trips]


def print_plan(plans: list, args: argparse.Namespace) -> None:
    """--dry-run: trips, recordings and models the run would train (nothing is written)."""
    from .. import fieldtrip

    if not any(p.recordings for p in plans):
        console.print(f"nothing new: no recordings in {args.inbox or args.paths}")
    for p in plans:
        console.print(
            f"[bold]trip {args.trip or p.name or '(named by its recordings)'}[/bold] "
            f"({p.folder or 'given paths'}): {len(p.recordings)} recording(s), {len(p.new)} new, "
            f"{len(p.relabel)} with new annotations; annotations {p.annotations or 'none'}, "
            f"ground truth {p.ground_truth or 'none'}"
        )
        for f in p.new + p.relabel:
            console.print(f"  ingest {f}" + (" (annotations changed)" if f in p.relabel else ""))
    specs = fieldtrip.model_specs(args.models, "all", args.train_frames, args.size_models)
    needed = fieldtrip.to_train(options.storage(args), specs, args.train)
    console.print("train: " + (", ".join(s.name for s in needed) or "nothing (all exist)"))
    console.print("then: build, detect, evaluate and report the trips (incremental)")


def cmd_run(args: argparse.Namespace) -> int:
    cfg = options.config(args).to_dict()
    if args.flow == "field-trip":
        plans = field_trip_plan(args)
        if args.dry_run:
            print_plan(plans, args)
            return 0
    else:
        from .. import fieldtrip

        storage = options.storage(args)
        if not fieldtrip.cultivar_trips(storage, args.cultivar):
            raise ValueError(f"no frames of cultivar {args.cultivar!r} in {storage.root}")
    # offline machines: no telemetry attempts (logged as errors), unless the user asks for them
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from peduncle_flows.field_trip import field_trip_flow, reprocess_cultivar_flow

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
            size_models=args.size_models,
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
    if result.get("nothing_new"):
        console.print(f"nothing new: no recordings in {args.inbox or args.paths}")
    print_reports(result["reports"])
    return 0


def print_reports(reports: dict[str, list[str]]) -> None:
    """The HTML reports a flow wrote, by trip."""
    for trip, html in reports.items():
        console.print(f"[bold]reports for {trip}:[/bold]")
        for path in html:
            console.print(f"  {path}")


def bench_argv(args: argparse.Namespace) -> list[str]:
    """`peduncle bench`'s options as the benchmarks' own command line."""
    argv = (["--quick"] if args.quick else []) + [a for n in args.only for a in ("--only", n)]
    return argv + (["--out", args.out] if args.out else [])


def cmd_bench(args: argparse.Namespace) -> int:
    from peduncle_benchmarks.__main__ import main as bench_main

    return bench_main(bench_argv(args))
