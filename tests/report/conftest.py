"""The synthetic storage (`factory`) and its reports, made once for the report tests."""

from __future__ import annotations

import pytest

from peduncle.report import write_reports
from peduncle.storage import Storage

from .factory import CFG, TRIP, make_storage


@pytest.fixture(scope="package")
def store(tmp_path_factory) -> Storage:
    return make_storage(tmp_path_factory.mktemp("report-storage"))


@pytest.fixture(scope="package")
def reports(store):
    return write_reports(store, CFG, TRIP)
