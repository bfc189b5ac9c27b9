"""Run the benchmarks: `peduncle bench [--quick] [--only NAME] [--out PATH]`.

`main(argv)` is what `peduncle bench` calls: it runs the suites in this process, prints the
table, writes the JSON (default ``bench-results/latest.json`` under the working directory) and
returns the exit status: 0, or 1 when any suite raised (the other suites still run and the
file is still written, with the failure under "failed").
"""

from __future__ import annotations

import argparse
import importlib
import time
import traceback
from pathlib import Path

from .common import payload, print_table, write_results

SUITES = ["simulator", "ingest", "build", "detect", "models", "end_to_end"]
DEFAULT_OUT = Path("bench-results") / "latest.json"  # relative: under the working directory


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="peduncle bench", description=__doc__.split("\n")[0])
    p.add_argument(
        "--quick", action="store_true", help="small sizes: checks every benchmark runs (CI)"
    )
    p.add_argument(
        "--only", action="append", choices=SUITES, metavar="NAME", help=f"one of {SUITES}"
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON file ({DEFAULT_OUT})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    suites = list(dict.fromkeys(args.only or SUITES))
    records, seconds, failed = [], {}, {}
    for name in suites:
        t0 = time.perf_counter()
        try:
            records += importlib.import_module(f"peduncle_benchmarks.bench_{name}").run(
                quick=args.quick
            )
        except Exception as exc:  # noqa: BLE001 - report it, run the other suites, exit 1
            traceback.print_exc()
            failed[name] = f"{type(exc).__name__}: {exc}"
        seconds[name] = time.perf_counter() - t0
        print(f"[bench] {name}: {seconds[name]:.1f} s" + (" FAILED" if name in failed else ""))
    print()
    print_table(records)
    data = payload(records, quick=args.quick, suites=suites, seconds=seconds, failed=failed)
    write_results(data, args.out)
    print(f"\n{len(records)} records, {sum(seconds.values()):.0f} s; results: {args.out}")
    if failed:
        print("failed: " + ", ".join(f"{k} ({v})" for k, v in failed.items()))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
