"""The reliability suite's counts (damage kinds tried, files generated, crashes, silent data loss,
outcomes), gathered across pytest-xdist workers by the hooks in ``tests/conftest.py``, written to
``<pytest basetemp>/reliability-counts.json`` (or ``$PEDUNCLE_RELIABILITY_COUNTS``) and printed
at the end of the run."""

from __future__ import annotations

from collections import Counter

COUNTS: dict = {"kinds": set(), "files": 0, "crashes": [], "silent_loss": [], "outcomes": Counter()}


def record(kind: str, files: int = 1, outcome: str | None = None) -> None:
    COUNTS["kinds"].add(kind)
    COUNTS["files"] += files
    if outcome:
        COUNTS["outcomes"][outcome] += files


def export() -> dict:
    """COUNTS as JSON-able data (what a worker hands the controller)."""
    return {**COUNTS, "kinds": sorted(COUNTS["kinds"]), "outcomes": dict(COUNTS["outcomes"])}


def merge(data: dict) -> None:
    """Add a worker's `export` to this process's COUNTS."""
    COUNTS["kinds"].update(data["kinds"])
    COUNTS["files"] += data["files"]
    COUNTS["crashes"] += data["crashes"]
    COUNTS["silent_loss"] += data["silent_loss"]
    COUNTS["outcomes"].update(data["outcomes"])


def report() -> dict:
    kinds = sorted(k for k in COUNTS["kinds"] if not k.startswith("control:"))
    return {
        "damage_kinds": len(kinds),
        "files_generated": COUNTS["files"],
        "crashes": len(COUNTS["crashes"]),
        "silent_data_loss": len(COUNTS["silent_loss"]),
        "outcomes": dict(sorted(COUNTS["outcomes"].items())),
        "kinds": kinds,
        "crash_details": COUNTS["crashes"][:20],
        "silent_loss_details": COUNTS["silent_loss"][:20],
    }
