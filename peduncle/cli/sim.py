"""Simulated field trips: `peduncle simulate` and `peduncle sim-hardness`."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rich.table import Table

from ..config import PipelineConfig
from . import options
from .console import ExitCode, console, emit, out, print_table, progress


def cmd_simulate(args: argparse.Namespace) -> int:
    from ..sim.params import cultivar_names, site_names
    from ..sim.trip import TripSpec, write_trip

    cfg = options.config(args)
    spec = TripSpec(
        cultivars=options.choices(args.cultivar, cultivar_names(), "cultivar"),
        sites=options.choices(args.site, site_names(), "site"),
        recordings=args.recordings,
        frames_per_recording=args.frames_per_recording,
        seed=args.seed,
        date=args.date,
        trip=args.trip,
        colour=args.colour,
        view=args.view,
        appearance=args.appearance,
        structure=args.structure,
    )
    total = len(spec.cultivars) * spec.recordings * spec.frames_per_recording
    start = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("simulate", total=total, rate="")

        def tick(_frame) -> None:
            done = bar.tasks[0].completed + 1
            bar.update(task, advance=1, rate=f"{done / (time.perf_counter() - start):.2f} frames/s")

        summary = write_trip(
            args.out, spec, cfg.camera, cfg.annotation, on_frame=tick, overwrite=args.overwrite
        )
    elapsed = time.perf_counter() - start
    out.print(
        f"wrote {summary.frames} frames in {len(summary.recordings)} recordings to "
        f"{args.out} in {elapsed:.1f} s ({summary.frames / elapsed:.2f} frames/s)"
    )
    emit(
        args,
        {
            "out": str(Path(args.out).resolve()),
            "frames": summary.frames,
            "recordings": [str(r) for r in summary.recordings],
            "seconds": elapsed,
        },
    )
    return ExitCode.DONE


def _hardness_results(args: argparse.Namespace, cfg: PipelineConfig, n_rec: int) -> dict[str, dict]:
    """`sim.hardness.hardness` for the command's options, with a progress bar per cultivar
    (the fit recordings' frames, then the scored ones)."""
    from ..sim.hardness import hardness
    from ..sim.params import cultivar_names, site_names

    cultivars = options.choices(args.cultivar, cultivar_names(), "cultivar")
    sites = options.choices(args.site, site_names(), "site")
    with progress() as bar:
        total = 2 * n_rec * args.frames_per_recording
        tasks = {c: bar.add_task(c, total=total, rate="") for c in cultivars}
        return hardness(
            cultivars,
            list(sites),
            n_rec,
            args.frames_per_recording,
            args.seed,
            cfg,
            on_frame=lambda c: bar.update(tasks[c], advance=1),
            view=args.view,
            appearance=args.appearance,
            structure=args.structure,
        )


def cmd_sim_hardness(args: argparse.Namespace) -> int:
    from ..sim.appearance import parse_appearance
    from ..sim.hardness import HardnessConfig, best_rule, describe_fit
    from ..sim.structure import parse_structure

    cfg = options.config(args)
    look = parse_appearance(args.appearance, args.view)  # an unknown effect: bad input, now
    plant = parse_structure(args.structure)  # likewise an unknown part
    per_rec = args.frames_per_recording
    n_rec = -(-args.frames // per_rec)
    fit_seed = args.seed + HardnessConfig().fit_seed_offset
    start = time.perf_counter()
    results = _hardness_results(args, cfg, n_rec)
    elapsed = time.perf_counter() - start
    n = n_rec * per_rec
    view = "" if args.view == "closeup" else f", {args.view} views"
    view += "" if plant.plain else f", plant with {plant.describe()}"
    table = Table(
        title=f"Trivial rules inside the RoI ({n} frames per cultivar{view}, seed {args.seed})",
        caption=f"fitted rules: fitted per cultivar on {n} frames of seed {fit_seed}",
    )
    table.add_column("cultivar")
    table.add_column("rule")
    table.add_column("on")
    for col in ("precision", "recall", "F1"):
        table.add_column(col, justify="right")
    table.add_column("fitted")
    worst, worst_at = 0.0, ""
    for cultivar, rules in results.items():
        for name, r in rules.items():
            table.add_row(
                cultivar,
                name,
                r["unit"],
                f"{r['precision']:.3f}",
                f"{r['recall']:.3f}",
                f"{r['f1']:.3f}",
                describe_fit(r),
            )
        name, f1 = best_rule(rules)
        if f1 > worst:
            worst, worst_at = f1, f"{name} ({cultivar})"
    print_table(table)
    summary = {
        "seed": args.seed,
        "frames_per_cultivar": n,
        "view": args.view,
        "appearance": look.describe(),
        "structure": plant.describe(),
        "fitted_on": {"seed": fit_seed, "frames_per_cultivar": n},
        "limit_f1": args.limit,
        "worst": {"f1": worst, "rule": worst_at},
        "seconds": elapsed,
        "results": results,
    }
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(summary, indent=2))
    emit(args, summary)
    if worst > args.limit:
        console.print(
            f"[red]a single-cue rule reaches F1 {worst:.3f} > {args.limit}: the scenes are too easy"
        )
        console.print(f"[red]worst: {worst_at}")
        return ExitCode.SOME_FAILED
    out.print(
        f"every single-cue rule stays at or below F1 {args.limit} (worst {worst:.3f}, {worst_at}; "
        f"{elapsed:.0f} s)"
    )
    return ExitCode.DONE
