"""The command line's output and exit codes.

Results (tables, the summary line of what was done, the paths written) go to stdout (`out`), so
they can be piped; progress bars, warnings and errors go to stderr (`console`). With ``--json``
stdout holds one JSON document, the command's summary (`emit`), and the human-readable results
move to stderr.

Exit codes, the same for every command (`ExitCode`): 0 done; 1 done, but some inputs failed (a
recording, a frame, an image) or the step could not finish (a lock held, no training data); 2 bad
usage or input (an unknown option, a bad config value, a missing file or name); 3 nothing to do
(no recordings found, an empty inbox).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import re
import sys
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")  # all but tab and newline
console = Console(stderr=True)
out = Console(soft_wrap=True)  # results; stderr under --json (`json_mode`)


class ExitCode(enum.IntEnum):
    DONE = 0
    SOME_FAILED = 1
    BAD_INPUT = 2
    NOTHING_TO_DO = 3


EXIT_CODES_HELP = (
    "exit status: 0 done; 1 done, but some inputs failed (or a check failed, or the step "
    "could not finish); "
    "2 bad usage or input; 3 nothing to do"
)


# under --json: whether the command emitted its summary, and the errors it printed (a command
# that fails before its summary still leaves one JSON document: `emit_failure`)
_json = {"on": False, "emitted": False, "errors": []}
# what the command has saved whole (a trained model): an interrupt after it, while the command
# still prints, says so rather than ask for a rerun that would do the work again
_saved: list[str] = []


def json_mode(on: bool) -> None:
    """``--json``: stdout is kept for the JSON summary; results are printed on stderr. Called
    as each command starts and ends, so it also forgets what the last command saved."""
    out.file = sys.stderr if on else None  # None: whatever sys.stdout is when printing
    _json.update(on=on, emitted=False, errors=[])
    _saved.clear()


def saved(what: str) -> None:
    """The command's result `what` is stored whole: nothing after this point needs a rerun."""
    _saved.append(what)


def stopped_message(how: str) -> str:
    """What an interrupt (`how`: "interrupted", "terminated") left: a rerun, or nothing to do."""
    if _saved:
        return f"{how} after {', '.join(_saved)} was saved whole: nothing needs to run again"
    return f"{how}: what was written before is kept; run the command again"


def emit_failure(code: int) -> None:
    """Under ``--json``, for a command that ends without its summary: ``{"exit_code": ...,
    "errors": [...]}`` on stdout, so that stdout is always one JSON document."""
    if _json["on"] and not _json["emitted"]:
        sys.stdout.write(json.dumps({"exit_code": int(code), "errors": _json["errors"]}) + "\n")
        sys.stdout.flush()


def emit(args: Any, summary: Any) -> None:
    """The command's summary (a dict or a dataclass) as JSON on stdout, when ``--json`` was
    given."""
    if getattr(args, "json", False):
        _json["emitted"] = True
        if dataclasses.is_dataclass(summary):
            summary = dataclasses.asdict(summary)
        # NaN / inf as null: json.dumps writes them as NaN, which is not JSON (a NaN truth cut
        # point once made `evaluate --json` unreadable, sweep 11)
        text = json.dumps(_finite(summary), indent=2, default=str, allow_nan=False)
        sys.stdout.write(text + "\n")
        sys.stdout.flush()


def _finite(value: Any) -> Any:
    """`value` with every non-finite float (in dicts, lists, tuples) made None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _finite(dataclasses.asdict(value))
    return value


def progress() -> Progress:
    """A progress bar on `console`: description, bar, done/total, a free `rate` text, ETA.
    Every task needs its `rate` field (``bar.add_task(..., rate="")``)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
        console=console,
    )


def plain(value: object) -> str:
    """Text from data (file names, recording names, error messages) made safe to print: no rich
    markup (a name like ``[/]`` would raise MarkupError or eat text) and no control characters
    (a file named with ``\\x1b[2J`` would clear the terminal)."""
    return escape(_CONTROL.sub("?", str(value)))


def print_error(exc: object) -> None:
    """``error: <exc>`` in red on `console`."""
    console.print(f"[red]error:[/red] {plain(exc)}", soft_wrap=True)
    _json["errors"].append(plain(exc))


def print_table(table: Table, min_width: int | None = None) -> None:
    """`table` on `out`, at least `min_width` columns wide if given (rich would fold it to a
    narrow terminal's width, or to 80 columns in a pipe)."""
    if min_width is None or out.width >= min_width:
        out.print(table, soft_wrap=False)
    else:  # a console is never printed wider than itself: a wider one on the same file
        Console(file=out.file, width=min_width).print(table)
