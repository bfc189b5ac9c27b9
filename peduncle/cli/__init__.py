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

import contextlib
import signal
import threading
from collections.abc import Iterator

from .console import ExitCode, emit_failure, json_mode, print_error, stopped_message
from .parser import build_parser, merge_common

__all__ = ["Terminated", "build_parser", "main"]

INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C
TERMINATED = 143  # 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, systemd, a container stop) raised in the main thread, so that it
    unwinds as Ctrl-C does: every ``finally`` and ``with`` runs (temporary folders such as the
    training checkpoint are removed, locks released). A KeyboardInterrupt, so code that lets
    Ctrl-C through lets it through too."""


def _raise_terminated(signum: int, frame: object) -> None:
    # a second SIGTERM while unwinding ends the process at once (the default action)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    raise Terminated(f"signal {signum}")


@contextlib.contextmanager
def sigterm_unwinds() -> Iterator[None]:
    """While the command runs: SIGTERM raises `Terminated` (its default action would end the
    process without running any clean-up). Only in the main thread, and only where SIGTERM
    still has its default action (a host that handles it itself keeps its handler)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: the process's arguments), run the command, return its exit status
    (`ExitCode`: 0 done, 1 some inputs failed or the step could not finish, 2 bad usage or
    input, 3 nothing to do; 130 after Ctrl-C, 143 after SIGTERM, both once cleaned up)."""
    from ..storage import LockError

    parser = build_parser()
    args = merge_common(parser.parse_args(argv), parser)
    json_mode(args.json)
    try:
        try:
            with sigterm_unwinds():
                code = int(args.func(args))
        except (ValueError, FileNotFoundError, NotADirectoryError) as exc:  # the input's fault
            print_error(exc)
            code = ExitCode.BAD_INPUT
        except LockError as exc:  # another writer holds the dataset or model: the step failed
            print_error(exc)
            code = ExitCode.SOME_FAILED
        except Terminated:  # unwound as Ctrl-C is: the same promise
            print_error(stopped_message("terminated"))
            code = TERMINATED
        except KeyboardInterrupt:  # every write is whole or not at all: a rerun goes on
            print_error(stopped_message("interrupted"))
            code = INTERRUPTED
        emit_failure(code)
        return code
    finally:
        json_mode(False)
