"""The comparative study: `peduncle study` (a thin command over `peduncle.study.run_study`)."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from rich.progress import Progress

from ..study import StudyConfig, StudyError, StudyProgress
from . import options
from .console import ExitCode, emit, out, print_error, progress

DEFAULTS = StudyConfig()  # the parser's help quotes these


def study_config(args: argparse.Namespace) -> StudyConfig:
    """The study's config: the defaults (or `--quick`'s tiny run), then each option given."""
    from ..sim.params import cultivar_names

    cfg = StudyConfig.quick() if args.quick else StudyConfig()
    given = {
        "sizes": args.sizes,
        "seeds": args.seeds,
        "kinds": args.models,
        "epochs": args.epochs,
        "dev_frames": args.dev_frames,
        "test_frames": args.test_frames,
        "train_frames_per_recording": args.train_frames_per_recording,
        "trip_frames_per_recording": args.trip_frames_per_recording,
    }
    if args.cultivar is not None:
        given["cultivars"] = options.choices(args.cultivar, cultivar_names(), "cultivar")
    return replace(cfg, **{k: v for k, v in given.items() if v is not None})


class BarProgress(StudyProgress):
    """The study's phases as rich progress bars (counts, rates, ETA), its log lines above."""

    def __init__(self, bar: Progress) -> None:
        super().__init__()
        self.bar, self.tasks = bar, {}

    def phase(self, name: str, total: int, unit: str) -> None:
        super().phase(name, total, unit)
        self.tasks[name] = self.bar.add_task(name, total=total, rate="")

    def advance(self, name: str, note: str = "") -> None:
        p = self.phases[name]
        p["done"] += 1
        per_s = p["done"] / max(time.perf_counter() - p["t0"], 1e-9)
        rate = f"{per_s:.2f} {p['unit']}/s" if per_s >= 1 else f"{60 * per_s:.2f} {p['unit']}/min"
        self.bar.update(self.tasks[name], advance=1, rate=rate)
        if note:
            self.log(f"{name} {p['done']}/{p['total']}: {note}")

    def log(self, text: str) -> None:
        self.bar.console.print(text, soft_wrap=True, highlight=False)


def _f(v: float | list | None) -> str:
    if isinstance(v, list):
        return f"[{v[0]:.3f}, {v[1]:.3f}]"
    return "-" if v is None else f"{v:.3f}"


def cmd_study(args: argparse.Namespace) -> int:
    from ..study import run_study

    cfg = study_config(args)
    pipeline = options.config(args)
    storage = options.storage(args)
    start = time.perf_counter()
    try:
        with progress() as bar:
            result = run_study(cfg, storage, pipeline, out=args.out, progress=BarProgress(bar))
    except StudyError as exc:
        print_error(exc)
        return ExitCode.SOME_FAILED
    s = result.summary
    for kind, h in s["headline"]["models"].items():
        t = h["test"]
        out.print(
            f"{kind}: chosen on {s['protocol']['choices_from']} at {h['train_frames']} frames, "
            f"seed {h['seed']}; test F1 raw {_f(t['f1_raw'])}, filtered {_f(t['f1_filtered'])} "
            f"{_f(t['f1_filtered_ci95'])}",
            soft_wrap=True,
        )
    comp = s["headline"]["comparison"]
    if comp and comp.get("f1_filtered"):
        out.print(f"chosen against chosen, filtered F1: {comp['f1_filtered']['verdict']}")
    run = result.run
    out.print(
        f"{run['models_trained']} model(s) trained, {run['models_reused']} reused; "
        f"{time.perf_counter() - start:.0f} s",
    )
    for p in result.paths.values():
        out.print(f"wrote {p}")
    emit(args, {"summary": s, "paths": result.paths})
    return ExitCode.DONE
