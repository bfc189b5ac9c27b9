"""The `peduncle` command line (console script ``peduncle = "peduncle.cli:main"``).

- `parser`: the argparse parser, every sub-command and option;
- `console`: the consoles (results on stdout, progress and messages on stderr), `--json`
  summaries, exit codes;
- `options`: parsed arguments -> config, storage, comma lists;
- commands by pipeline step, each a thin `cmd_*` over a `peduncle` function: `sim` (simulate,
  sim-hardness), `data` (ingest, ingest-images, build), `models` (train, detect), `results`
  (evaluate, report), `run` (run field-trip / reprocess-cultivar, bench; the only ones that
  import Prefect, and only when run).
"""

from __future__ import annotations

from .console import ExitCode, emit_failure, json_mode, print_error
from .parser import build_parser, merge_common

__all__ = ["build_parser", "main"]

INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: the process's arguments), run the command, return its exit status
    (`ExitCode`: 0 done, 1 some inputs failed or the step could not finish, 2 bad usage or
    input, 3 nothing to do)."""
    from ..storage import LockError

    args = merge_common(build_parser().parse_args(argv))
    json_mode(args.json)
    try:
        try:
            code = int(args.func(args))
        except (ValueError, FileNotFoundError, NotADirectoryError) as exc:  # the input's fault
            print_error(exc)
            code = ExitCode.BAD_INPUT
        except LockError as exc:  # another writer holds the dataset or model: the step failed
            print_error(exc)
            code = ExitCode.SOME_FAILED
        except KeyboardInterrupt:  # every write is whole or not at all: a rerun goes on
            print_error("interrupted: what was written before is kept; run the command again")
            code = INTERRUPTED
        emit_failure(code)
        return code
    finally:
        json_mode(False)
