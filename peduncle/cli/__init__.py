"""The `peduncle` command line (console script ``peduncle = "peduncle.cli:main"``).

- `parser`: the argparse parser, every sub-command and option;
- `console`: the rich console (stderr), progress bars, printing helpers;
- `options`: parsed arguments -> config, storage, comma lists;
- commands by pipeline step, each a thin `cmd_*` over a `peduncle` function: `sim` (simulate,
  sim-hardness), `data` (ingest, ingest-images, build), `models` (train, detect), `results`
  (evaluate, report), `run` (run field-trip / reprocess-cultivar, bench; the only ones that
  import Prefect, and only when run).
"""

from __future__ import annotations

from .console import print_error
from .parser import build_parser

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: the process's arguments), run the command, return its exit status:
    0 done, 1 the step failed (its message says why), 2 bad input (argparse's usage errors
    too)."""
    from ..storage import LockError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print_error(exc)
        return 2
    except LockError as exc:  # another writer holds the dataset or model: the step failed
        print_error(exc)
        return 1
