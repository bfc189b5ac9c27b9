"""Run the benchmarks: `python -m benchmarks [--quick] [--only NAME] [--out PATH]`."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from .common import print_table, write_results

SUITES = ["simulator", "ingest", "build", "detect", "models"]


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks")
    p.add_argument("--quick", action="store_true", help="small sizes: checks every benchmark runs")
    p.add_argument("--only", action="append", choices=SUITES)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "latest.json")
    args = p.parse_args()
    records = []
    for name in args.only or SUITES:
        records += importlib.import_module(f"benchmarks.bench_{name}").run(quick=args.quick)
    print_table(records)
    write_results(records, args.out)
    print(f"results: {args.out}")


if __name__ == "__main__":
    main()
