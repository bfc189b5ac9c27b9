"""Seeing what is stored: `peduncle models`, `peduncle trips`, `peduncle sql` (`peduncle.catalog`).

Results (tables, or JSON with ``--json``, CSV with ``--csv``) go to stdout; messages to stderr.
Exit codes: 0 done; 1 the command could not run (DuckDB missing); 2 bad input (an unknown model
or trip, a failing query, a URL root for sql); 3 nothing to show (no models, no trips, no
datasets).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from typing import Any

from rich.table import Table
from rich.text import Text

from .. import catalog
from ..names import listed
from . import options
from .console import ExitCode, console, emit, plain, print_error, print_table

WIDE = 140  # the tables' least width: a pipe's 80 columns would fold every cell
# shown in --help: how each step's state is decided
STATES_HELP = (
    "states: done (there, and a rerun of the steps up to it would not change it), stale (a "
    "rerun would change it), missing, n/a (metrics and report of a trip with no recording in "
    "the evaluated split: training data). Build and detections are checked as build and detect "
    "check them; metrics and the report by the model versions they were made from"
)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add `models`, `trips` and `sql` to the sub-commands `sub` (the common options,
    ``--storage``, ``--json``, ``--config``, ``--set``, are added by `parser.build_parser`)."""
    m = sub.add_parser(
        "models",
        help="stored models: versions (LATEST marked), what each was trained on, validation",
    )
    m.add_argument("--name", help="only this model, e.g. pfh-svm-all (default: every model)")
    m.set_defaults(func=cmd_models)

    t = sub.add_parser(
        "trips",
        help="each trip: cultivars, sites, frames, split, and which steps are done or stale",
        description=STATES_HELP,
    )
    t.add_argument("--trip", type=options.slug("trip"), help="only this trip (default: every trip)")
    t.add_argument(
        "--quick",
        action="store_true",
        help="judge detections by model version and coverage only, without loading the models "
        "(faster; a changed filter or pose config or a rebuild is then not seen)",
    )
    t.set_defaults(func=cmd_trips)

    q = sub.add_parser(
        "sql",
        help="a SQL query (DuckDB, embedded) over the datasets, each a view named after it",
        description="Each dataset with data is a view named after it (frames, rois, points, "
        "detections, metrics, ...), partition columns as strings. Read only; a local storage "
        f"root only. Needs DuckDB ({catalog.SQL_EXTRA}).",
    )
    q.add_argument("query", help='the query, e.g. "SELECT trip, count(*) FROM frames GROUP BY 1"')
    q.add_argument("--csv", action="store_true", help="print the result as CSV on stdout")
    q.set_defaults(func=cmd_sql)


def _table(title: str | None, header: tuple[str, ...], rows: list[list[str]], keep: int) -> Table:
    """Rows as a table whose first `keep` columns (names, versions) are never cut short (the
    others wrap); cells are plain text, not markup."""
    table = Table(title=title)
    for i, col in enumerate(header):
        width = max([len(col), *(len(r[i]) for r in rows)]) if i < keep else None
        table.add_column(col, no_wrap=i < keep, min_width=width)
    for r in rows:
        table.add_row(*(Text(c) for c in r))
    return table


def _figures(d: dict, keys: tuple[str, ...]) -> str:
    return ", ".join(
        f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
        for k in keys
        if (v := d.get(k)) is not None
    )


def cmd_models(args: argparse.Namespace) -> int:
    storage = options.storage(args)
    found = catalog.models(storage, args.name)  # CatalogError: a ValueError, main's exit 2
    if not found:
        console.print(f"no models in {storage.location(storage.models_path())}")
        return ExitCode.NOTHING_TO_DO
    problems = [p for m in found for p in m.problems]
    for p in problems:  # on stderr, as the --json output carries them too
        console.print(f"[yellow]{plain(p)}", soft_wrap=True)
    if args.json:
        emit(args, [dataclasses.asdict(m) for m in found])
        return ExitCode.DONE
    rows = []
    for m in found:
        for v in m.versions:
            on = dict(v.trained_on)
            frames = on.pop("frames", None)
            if frames:
                on["frames"] = "/".join(
                    str(frames[k]) for k in ("used", "available") if k in frames
                )
            on["trips"] = ",".join(on.get("trips", [])) or None
            rows.append(
                [
                    m.name,
                    v.version + (" (LATEST)" if v.latest else ""),
                    v.kind or "?",
                    v.created or "?",
                    _figures(on, ("cultivar", "frames", "trips", "seed", "epochs")),
                    _figures(
                        v.validation,
                        ("f1", "threshold", "filtered_f1", "filtered_threshold", "held_out_f1"),
                    ),
                ]
            )
    header = ("name", "version", "kind", "created", "trained on", "validation")
    print_table(_table(f"models in {storage.root}", header, rows, keep=2), WIDE)
    for m in found:
        for v in m.versions:
            if v.data_changed and v.latest:
                console.print(
                    f"[yellow]{plain(m.name)}@{plain(v.version)} learnt from "
                    f"{len(v.data_changed)} recording(s) whose rows have changed since "
                    f"({plain(listed(v.data_changed))}): its validation figures are of the old data; train it again",
                    soft_wrap=True,
                )
    return ExitCode.DONE


def _step(s: dict) -> str:
    text = s["state"]
    if s.get("made_with") == "deleted":
        text += " (model no longer stored)"
    elif s.get("made_with") == "no latest":
        text += " (model without a latest version)"
    elif s.get("made_with") and s["made_with"] != "latest":
        text += f" ({s['made_with']} version)"
    return text


def cmd_trips(args: argparse.Namespace) -> int:
    storage = options.storage(args)
    cfg = options.config(args)
    found = catalog.trips(storage, cfg, args.trip, quick=args.quick)  # CatalogError: exit 2
    if not found:
        console.print(f"no trips in {storage.root}")
        return ExitCode.NOTHING_TO_DO
    if args.json:
        emit(args, [dataclasses.asdict(t) for t in found])
        return ExitCode.DONE
    trips, steps = [], []
    for t in found:
        trips.append(
            [
                t.trip,
                ", ".join(t.cultivars),
                ", ".join(t.sites),
                str(t.recordings),
                f"{t.frames['total']} ({t.frames['labelled']})",
                ", ".join(f"{s} {n}" for s, n in t.splits.items()),
                t.build["state"],
            ]
        )
        steps += [
            [t.trip, model, *(_step(s[k]) for k in ("detections", "metrics", "report"))]
            for model, s in t.models.items()
        ]
    header = ("trip", "cultivars", "sites", "recordings", "frames (labelled)", "split", "build")
    print_table(_table(f"trips in {storage.root}", header, trips, keep=1), WIDE)
    if steps:
        title = f"steps per model ({cfg.evaluation.split} split metrics)"
        header = ("trip", "model", "detections", "metrics", "report")
        print_table(_table(title, header, steps, keep=2), WIDE)
    return ExitCode.DONE


def _cell(value: Any) -> Any:
    """A result's value as it prints: binary (images) as its size, not its bytes."""
    return f"<{len(value)} bytes>" if isinstance(value, bytes | bytearray | memoryview) else value


def cmd_sql(args: argparse.Namespace) -> int:
    storage = options.storage(args)
    if args.json and args.csv:
        print_error("give --json or --csv, not both")
        return ExitCode.BAD_INPUT
    try:
        result = catalog.sql(storage, args.query)
    except ImportError as exc:
        print_error(exc)
        return ExitCode.SOME_FAILED
    except catalog.NothingStored as exc:  # other CatalogErrors: main's exit 2
        console.print(plain(exc))
        return ExitCode.NOTHING_TO_DO
    for why in result.unread.values():
        console.print(f"[yellow]{plain(why)}", soft_wrap=True)
    rows = [[_cell(v) for v in r] for r in result.rows]
    if args.json:
        emit(args, [dict(zip(result.columns, r, strict=True)) for r in rows])
    elif args.csv:
        writer = csv.writer(sys.stdout, lineterminator="\n")
        writer.writerow(result.columns)
        writer.writerows(rows)
    else:
        cells = [["" if v is None else str(v) for v in r] for r in rows]
        print_table(_table(None, tuple(result.columns), cells, keep=0))
    console.print(f"{len(rows)} row(s)")
    return ExitCode.DONE
