"""The command line's output: the rich console (stderr), its progress bars, and printing helpers.

Messages, progress and summaries go to stderr (`console`); tables meant to be read or piped
(sim-hardness, ingest) go to stdout (`print_table`).
"""

from __future__ import annotations

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

console = Console(stderr=True)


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


def print_error(exc: object) -> None:
    """``error: <exc>`` in red on `console`."""
    console.print(f"[red]error:[/red] {exc}")


def print_table(table: Table, min_width: int | None = None) -> None:
    """`table` on stdout, on a console at least `min_width` columns wide if given."""
    out = Console()
    if min_width is not None:
        out = Console(width=max(out.width, min_width))
    out.print(table)
