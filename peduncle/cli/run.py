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


def cmd_run(args: argparse.Namespace) -> int:
    # offline machines: no telemetry attempts (logged as errors), unless the user asks for them
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from peduncle_flows.field_trip import field_trip_flow, reprocess_cultivar_flow

    cfg = options.config(args).to_dict()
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
