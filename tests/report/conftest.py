"""The synthetic storage (`factory`) and its reports, made once for the report tests."""

from __future__ import annotations

import pytest

from peduncle.report import ReportPaths, write_reports, write_unlabelled_reports
from peduncle.storage import Storage

from .factory import CFG, LATER, TRIP, UNLABELLED, make_storage, write_frames, write_trip


@pytest.fixture(scope="package")
def store(tmp_path_factory) -> Storage:
    return make_storage(tmp_path_factory.mktemp("report-storage"))


@pytest.fixture(scope="package")
def reports(store):
    return write_reports(store, CFG, TRIP)


@pytest.fixture(scope="package")
def trips(tmp_path_factory) -> tuple[Storage, dict[str, ReportPaths]]:
    """A storage of its own, reported trip by trip as the field trips came in: 2026-03-02 (its
    frames name its date), 2026-03-09 (its frames name none), then a trip without annotations;
    2026-02-01 was evaluated but never reported."""
    storage = make_storage(tmp_path_factory.mktemp("trips-storage"))
    write_frames(storage, TRIP, TRIP)
    for trip in (LATER, UNLABELLED):
        write_frames(storage, trip, None)
    write_trip(storage, UNLABELLED, labelled=False)
    paths = {trip: write_reports(storage, CFG, trip) for trip in (TRIP, LATER)}
    paths[UNLABELLED] = write_unlabelled_reports(storage, UNLABELLED)
    return storage, paths
