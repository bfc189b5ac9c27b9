"""What an ingest skipped and why: problems, and the rows of the ``ingest_errors`` dataset.

A problem with one frame (or one label, or the damage of a file) is recorded and the ingest goes
on; with ``strict`` any problem fails the whole input instead and nothing is written.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..names import listed
from ..recording.reader import RecordingError


@dataclass
class Problem:
    level: str  # recording | frame | labels | damage
    reason: str
    topic: str | None = None
    stamp_ns: int | None = None
    log_time_ns: int | None = None


def error_rows(
    problems: list[Problem], file: str, stem: str, sha: str, facts: dict | None
) -> list[dict]:
    """The ingest_errors rows of one input file's problems (`facts`: its cultivar and trip)."""
    facts = facts or {}
    return [
        {
            "file": file,
            "recording": stem,
            "recording_sha256": sha,
            "cultivar": facts.get("cultivar"),
            "trip": facts.get("trip"),
            "level": p.level,
            "topic": p.topic,
            "stamp_ns": p.stamp_ns,
            "log_time_ns": p.log_time_ns,
            "reason": p.reason,
        }
        for p in problems
    ]


def strict_failure(path: str, problems: list[Problem]) -> RecordingError:
    """The error a --strict ingest raises: how many problems, the first five of them."""
    head = [
        p.reason + (f" (stamp {p.stamp_ns})" if p.stamp_ns is not None else "") for p in problems
    ]
    return RecordingError(
        f"{path}: --strict: {len(problems)} problem(s), nothing written: {listed(head, 5, '; ')}"
    )
