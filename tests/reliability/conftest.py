"""Fixtures of the reliability suite, and the counts it reports.

The counts (damage kinds tried, files generated, crashes, silent data loss, ...) are written to
``<pytest basetemp>/reliability-counts.json`` (or ``$PEDUNCLE_RELIABILITY_COUNTS``) and printed
at the end of the run.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from pathlib import Path

import pytest

from peduncle.ingest.recordings import ingest_recording
from peduncle.storage import Storage
from tests.recording import factory as F

from . import damage as DM

COUNTS: dict = {"kinds": set(), "files": 0, "crashes": [], "silent_loss": [], "outcomes": Counter()}


def record(kind: str, files: int = 1, outcome: str | None = None) -> None:
    COUNTS["kinds"].add(kind)
    COUNTS["files"] += files
    if outcome:
        COUNTS["outcomes"][outcome] += files


def _report() -> dict:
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


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    if not COUNTS["kinds"]:
        return
    report = _report()
    target = os.environ.get("PEDUNCLE_RELIABILITY_COUNTS") or str(
        Path(str(config._tmp_path_factory.getbasetemp())) / "reliability-counts.json"
    )
    Path(target).write_text(json.dumps(report, indent=2))
    terminalreporter.write_line(
        f"reliability: {report['damage_kinds']} damage kinds, {report['files_generated']} files, "
        f"{report['crashes']} crashes, {report['silent_data_loss']} silent data loss "
        f"({report['outcomes']}) -> {target}"
    )


FRAMES = 6


@pytest.fixture(scope="session")
def frames():
    return F.make_frames(FRAMES, seed=21)


@pytest.fixture(scope="session")
def base(tmp_path_factory, frames):
    """One valid chunked ROS 2 recording (several small chunks) and its byte layout."""
    d = tmp_path_factory.mktemp("base")
    path = DM.write_ros2(d / "base.mcap", DM.ros2_messages(frames), DM.META, chunk_size=4096)
    lay = DM.layout(path)
    assert len(lay.chunks) >= 4, lay
    return path, lay


@pytest.fixture(scope="session")
def previous(tmp_path_factory):
    """A storage root already holding a dataset (another recording), to be left untouched."""
    d = tmp_path_factory.mktemp("previous")
    rec = F.write(d / "earlier.mcap", F.make_frames(2, seed=5))
    store = d / "storage"
    s = ingest_recording(rec, Storage(str(store)))
    assert s.ok and s.frames == 2
    return store


@pytest.fixture
def fresh(previous, tmp_path):
    """A copy of the previous storage root, per test."""

    n = [0]

    def make(name: str = "storage") -> Path:
        n[0] += 1
        dst = tmp_path / f"{name}-{n[0]}"
        shutil.copytree(previous, dst)
        return dst

    return make
