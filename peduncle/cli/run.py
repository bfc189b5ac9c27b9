"""Orchestration: `peduncle run` (the Prefect flows) and `peduncle bench` (the benchmarks).

The flows and the benchmarks live outside the package (``peduncle_flows``,
``peduncle_benchmarks``) and bring Prefect with them: they are imported inside the commands only,
so the rest of the command line, and the ``peduncle`` package, never import Prefect.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from rich.table import Table

from ..names import listed
from . import options
from .console import ExitCode, console, emit, out, plain, print_error, print_table


def field_trip_inputs(args: argparse.Namespace) -> list:
    """The trips `run field-trip` would process, checked before Prefect starts (a typo'd
    inbox fails here in a second, not after a server start and retries)."""
    from .. import fieldtrip

    trips = fieldtrip.find_trips(args.inbox, args.paths or None)
    if args.trip and len(trips) > 1:
        raise ValueError(
            f"--trip names one trip, but inbox {args.inbox} holds {len(trips)} trip folders "
            "(each folder names its own trip)"
        )
    return trips


def print_plan(trips: list, args: argparse.Namespace) -> dict:
    """--dry-run: trips, recordings and models the run would train (nothing is written);
    returns the same as a summary."""
    from .. import fieldtrip

    storage = options.storage(args)
    given = {"cultivar": args.cultivar, "site": args.site, "date": args.date}
    plans = [fieldtrip.plan_trip(storage, t, given) for t in trips]  # hashes every recording
    plans, copies = fieldtrip.read_once(plans)
    for note in fieldtrip.passed_over(args.inbox) + copies + fieldtrip.kept_values(plans, given):
        console.print(f"[yellow]warning:[/yellow] {plain(note)}", soft_wrap=True)
    if not any(p.recordings for p in plans):
        console.print(f"nothing new: no recordings in {args.inbox or args.paths}")
    for p in plans:
        out.print(
            f"[bold]trip {args.trip or p.name or '(named by its recordings)'}[/bold] "
            f"({p.folder or 'given paths'}): {len(p.recordings)} recording(s), {len(p.new)} new, "
            f"{len(p.relabel)} with new annotations; annotations {p.annotations or 'none'}, "
            f"ground truth {p.ground_truth or 'none'}"
        )
        for f in p.new + p.relabel:
            out.print(f"  ingest {f}" + (" (annotations changed)" if f in p.relabel else ""))
        for f, missing in p.fill.items():
            out.print(f"  ingest {f} again ({fieldtrip.fill_reason(missing)})")
        for f, left in fieldtrip.moved_by_labels(p, args.trip or p.name).items():
            out.print(f"  move {f} from trip {left} (its annotations here differ from those there)")
        kept = fieldtrip.kept_elsewhere(p, args.trip or p.name)
        for f, where in kept.items():
            out.print(f"  keep {f} in trip {where} (already ingested there: the same bytes)")
        if p.ground_truth and p.recordings and set(kept) >= set(p.recordings):
            # a copy of another trip's folder: the run warns its truth matches no frame here
            out.print(
                f"  ground truth {p.ground_truth}: not used (a trip folder's truth is its own "
                f"trip's, and every recording stays in {', '.join(sorted(set(kept.values())))})"
            )
    specs = fieldtrip.model_specs(args.models, "all", args.train_frames, args.size_models)
    needed = fieldtrip.to_train(storage, specs, args.train)
    out.print("train: " + (", ".join(s.name for s in needed) or "nothing (all exist)"))
    out.print("then: build, detect, evaluate and report the trips (incremental)")
    return {
        "dry_run": True,
        "trips": [p.to_dict() for p in plans],
        "train": [s.name for s in needed],
    }


def cmd_run(args: argparse.Namespace) -> int:
    cfg = options.config(args).to_dict()
    if args.flow == "field-trip":
        trips = field_trip_inputs(args)
        if args.dry_run:
            summary = print_plan(trips, args)
            emit(args, summary)
            return (
                ExitCode.DONE
                if any(t["recordings"] for t in summary["trips"])
                else ExitCode.NOTHING_TO_DO
            )
    else:
        from .. import fieldtrip

        storage = options.storage(args)
        if not fieldtrip.cultivar_trips(storage, args.cultivar):
            raise ValueError(f"no frames of cultivar {args.cultivar!r} in {storage.root}")
        if not args.retrain:  # before Prefect starts (once after 30 s and a traceback)
            fieldtrip.models_for(
                storage, fieldtrip.model_specs(args.models, args.cultivar), args.cultivar
            )
    # offline machines: no telemetry attempts (logged as errors), unless the user asks for them
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    # the embedded server's start: Prefect's 20 s default timed out on a busy 2-core machine
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "300")
    from peduncle_flows.server import embedded_server_in_own_session

    embedded_server_in_own_session()  # before the flows import Prefect's client
    from peduncle_flows.field_trip import field_trip_flow, reprocess_cultivar_flow

    runner = {
        "task_runner": args.task_runner,
        "dask_address": args.dask_address,
        "dask_workers": args.dask_workers,
    }
    if args.flow == "field-trip":
        state = field_trip_flow(
            inbox=args.inbox,
            paths=args.paths or None,
            storage=args.storage,
            trip=args.trip,
            cultivar_if_missing=args.cultivar,
            site_if_missing=args.site,
            date_if_missing=args.date,
            split=args.split,
            train=args.train,
            models=args.models,
            train_frames=args.train_frames,
            size_models=args.size_models,
            seed=args.seed,
            config=cfg,
            return_state=True,
            **runner,
        )
    else:
        state = reprocess_cultivar_flow(
            cultivar=args.cultivar,
            storage=args.storage,
            retrain=args.retrain,
            models=args.models,
            seed=args.seed,
            config=cfg,
            return_state=True,
            **runner,
        )
    run_id = state.state_details.flow_run_id
    console.print(f"flow run {run_id}: {ui_link(run_id)}", soft_wrap=True)
    try:
        result = state.result()  # raises the flow's error, if it failed
    except (ValueError, FileNotFoundError, NotADirectoryError):
        raise  # bad input (exit 2)
    except Exception as exc:  # once a traceback: the flow's error, said once
        print_error(f"flow run {run_id} failed: {type(exc).__name__}: {exc}")
        return ExitCode.SOME_FAILED
    print_steps(result["steps"])
    print_reports(result["reports"])
    emit(args, {"flow_run_id": str(run_id), **result})
    failed = result.get("failed") or []
    if failed:  # once exit 0 with recordings failed
        console.print(f"{len(failed)} recording(s) failed (see ingest_errors): {listed(failed)}")
        return ExitCode.SOME_FAILED
    if result.get("nothing_new"):
        console.print(f"nothing new: no recordings in {args.inbox or args.paths}")
        return ExitCode.NOTHING_TO_DO
    return ExitCode.DONE


def ui_link(run_id: object) -> str:
    """How to open a flow run in the Prefect UI: its URL on a Prefect server, or how to start
    one on the ephemeral run's database."""
    from prefect.settings import PREFECT_API_URL, PREFECT_UI_URL

    path = f"/runs/flow-run/{run_id}"
    if PREFECT_API_URL.value():
        return f"open {PREFECT_UI_URL.value()}{path}"
    return (
        "kept in the local Prefect database: run `prefect server start` and open "
        f"http://127.0.0.1:4200{path}"
    )


def print_steps(steps: list[dict]) -> None:
    """The run's steps: what each did, in how long, how fast (stdout)."""
    table = Table(title="steps")
    for col in ("step", "done", "seconds", "rate"):
        table.add_column(col, justify="right" if col in ("seconds", "rate") else "left")
    for s in steps:
        rate = (
            f"{s['items'] / s['seconds']:.1f} {s['unit']}/s" if s["unit"] and s["seconds"] else ""
        )
        table.add_row(s["step"], s["done"], f"{s['seconds']:.1f}", rate)
    print_table(table, min_width=120)


def print_reports(reports: dict[str, list[str]]) -> None:
    """The HTML reports a flow wrote, by trip (stdout)."""
    for trip, html in reports.items():
        out.print(f"[bold]reports for {trip}:[/bold]")
        for path in html:
            out.print(f"  {path}")


def bench_argv(args: argparse.Namespace) -> list[str]:
    """`peduncle bench`'s options as the benchmarks' own command line."""
    argv = (["--quick"] if args.quick else []) + [a for n in args.only for a in ("--only", n)]
    return argv + (["--out", args.out] if args.out else [])


def cmd_bench(args: argparse.Namespace) -> int:
    from peduncle_benchmarks.__main__ import DEFAULT_OUT
    from peduncle_benchmarks.__main__ import main as bench_main

    if not args.json:
        return bench_main(bench_argv(args))
    with contextlib.redirect_stdout(sys.stderr):  # the figures' table; stdout keeps the JSON
        rc = bench_main(bench_argv(args))
    emit(args, json.loads(Path(args.out or DEFAULT_OUT).read_text()))
    return rc
