"""Reading a trip's results (`peduncle.report.data`): clear errors for what is missing."""

from __future__ import annotations

import math
import shutil

import pytest

from peduncle.report import ReportError, write_reports
from peduncle.report.data import clean, previous_trip
from peduncle.storage import Storage

from .factory import CFG, PREVIOUS, TRIP


def test_errors_are_clear(store, tmp_path):
    with pytest.raises(ReportError, match="2030-01-01.*trips with metrics: 2026-02-01, 2026-03-02"):
        write_reports(store, CFG, "2030-01-01")
    with pytest.raises(ReportError, match="metrics.*missing"):
        write_reports(Storage(tmp_path / "empty"), CFG, TRIP)
    with pytest.raises(ReportError, match="bad trip"):
        write_reports(store, CFG, "../etc")
    part = tmp_path / "copy"
    shutil.copytree(store.base, part)
    shutil.rmtree(part / "datasets" / "rois")
    with pytest.raises(ReportError, match="'rois' is missing"):
        write_reports(Storage(part), CFG, TRIP)


def test_clean_drops_what_json_cannot_hold():
    value = {"a": [1.0, math.nan, (math.inf, 2)], "b": {"c": -math.inf, "d": "x"}}
    assert clean(value) == {"a": [1.0, None, [None, 2]], "b": {"c": None, "d": "x"}}


def test_previous_trip(store):
    name, rows = previous_trip(store, TRIP, "test")
    assert name == PREVIOUS
    assert {(r["model"], r["cultivar"]) for r in rows} == {
        ("pfh-svm-all", c) for c in ("all", "ducati", "mercuno")
    }
    assert previous_trip(store, PREVIOUS, "test") == (None, [])
