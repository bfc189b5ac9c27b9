"""The `peduncle` command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from .config import CULTIVARS, SITES, PipelineConfig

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
    from .sim.trip import TripSpec, write_trip

    cfg = PipelineConfig.load(args.config, args.set)
    spec = TripSpec(
        cultivars=_choices(args.cultivar, CULTIVARS, "cultivar"),
        sites=_choices(args.site, SITES, "site"),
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

    cfg = PipelineConfig.load(args.config, args.set)
    cultivars = _choices(args.cultivar, CULTIVARS, "cultivar")
    sites = _choices(args.site, SITES, "site")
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
