"""Fixtures of the reliability suite (its counts: `counts`)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from peduncle.ingest.recordings import ingest_recording
from peduncle.storage import Storage
from tests.recording import factory as F

from . import damage as DM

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
