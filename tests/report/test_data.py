"""Reading a trip's results (`peduncle.report.data`): clear errors for what is missing."""

from __future__ import annotations

import dataclasses
import math
import shutil
from types import SimpleNamespace

import pytest

from peduncle.report import ReportError, write_reports
from peduncle.report.data import clean, previous_trip, reported_trips, root_location
from peduncle.storage import Storage

from .factory import CFG, PREVIOUS, TRIP


def test_errors_are_clear(store, tmp_path):
    with pytest.raises(
        ReportError,
        match="2030-01-01.*trips with metrics of that split: 2026-02-01, 2026-03-02, 2026-03-09",
    ):
        write_reports(store, CFG, "2030-01-01")
    # a trip evaluated on another split only (sweep 4, H8): once listed as "with metrics"
    other = dataclasses.replace(CFG, evaluation=dataclasses.replace(CFG.evaluation, split="all"))
    with pytest.raises(ReportError, match=f"{TRIP}.*evaluated on split test only"):
        write_reports(store, other, TRIP)
    with pytest.raises(ReportError, match="metrics.*missing"):
        write_reports(Storage(tmp_path / "empty"), CFG, TRIP)
    with pytest.raises(ReportError, match="bad trip"):
        write_reports(store, CFG, "../etc")
    part = tmp_path / "copy"
    shutil.copytree(store.base, part)
    shutil.rmtree(part / "datasets" / "rois")
    with pytest.raises(ReportError, match="'rois' is missing"):
        write_reports(Storage(part), CFG, TRIP)


def test_a_trip_with_nothing_to_evaluate_is_told_so(store, tmp_path):
    """Sweep 13, U7: "run evaluate for this trip" came right after evaluate passed over it."""
    from .factory import _row

    copy = Storage(shutil.copytree(store.base, tmp_path / "copy"))
    where = {"cultivar": "ducati", "trip": "2026-04-01"}
    copy.replace("frames", "f" * 32, [_row("frames", recording="r", stamp_ns=1, **where)], **where)
    with pytest.raises(ReportError, match="nothing to evaluate: it has no RoIs of that split"):
        write_reports(copy, CFG, "2026-04-01")
    rois = [_row("rois", recording="r", stamp_ns=1, split="test", **where)]
    copy.replace("rois", "a" * 32, rois, **where)
    with pytest.raises(ReportError, match="no detections of that split: run detect"):
        write_reports(copy, CFG, "2026-04-01")
    at = {**where, "model": "pfh-svm-all"}
    dets = [_row("detections", recording="r", stamp_ns=1, split="test", **at)]
    copy.replace("detections", "d" * 32, dets, **at)
    with pytest.raises(ReportError, match="nothing to evaluate: none of its RoIs is labelled"):
        write_reports(copy, CFG, "2026-04-01")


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


def test_root_location_is_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert root_location(Storage("storage")) == str(tmp_path.resolve() / "storage")
    assert root_location(SimpleNamespace(root="s3://bucket/prefix")) == "s3://bucket/prefix"


def test_reported_trips(tmp_path):
    s = Storage(tmp_path / "s")
    s.write_bytes(s.report_path("2026-01-01", "summary.json"), b'{"trip": "2026-01-01"}')
    s.write_bytes(s.report_path("2026-01-02", "all.html"), b"no summary: not listed")
    s.write_bytes(s.path("reports", "_trends", "all.html"), b"not a trip")
    s.write_bytes(s.path("reports", "sim-hardness.json"), b"{}")
    assert reported_trips(s) == {"2026-01-01": {"trip": "2026-01-01"}}
    s.write_bytes(s.report_path("2026-01-03", "summary.json"), b"{not json")
    with pytest.raises(ReportError, match="2026-01-03/summary.json: not JSON"):
        reported_trips(s)


def test_trips_are_ordered_by_their_date_not_their_name(tmp_path):
    """Sweep 5, K8: `week9` (2026-03-02) and `week10` (2026-03-09) sorted by name, so week9's
    "since the previous trip" compared it with the later week10, and the trends ran backwards."""
    from peduncle.report.data import trip_order

    from .factory import make_storage, write_frames

    storage = make_storage(tmp_path / "st")
    write_frames(storage, "week10", "2026-03-09")
    write_frames(storage, "week9", "2026-03-02")
    order = trip_order(storage)
    assert sorted(["week10", "week9", "2026-03-05"], key=order) == ["week9", "2026-03-05", "week10"]


def test_test_recordings_a_model_learnt_from_are_said_not_held_out(tmp_path):
    """Sweep 14, V5: evaluate said so, the report called the figures held out. Sweep 18, Z2:
    nor were recordings holding frames the model learnt from as images (`dd`, whose frame is
    image `bb`'s pixels) said."""
    from peduncle.report import _not_held_out
    from peduncle.storage import Storage

    from .factory import _row

    storage = Storage(tmp_path / "st")
    frames = {"bb": ["c1"], "dd": ["c2", "c1"], "cc": [None]}  # colour_sha256 of each frame
    for sha, colours in frames.items():
        rows = [
            _row("frames", recording=sha, recording_sha256=sha, stamp_ns=i, colour_sha256=c)
            for i, c in enumerate(colours)
        ]
        storage.replace("frames", sha * 8, rows, cultivar="c", trip="t")
    manifest = {"datasets": {"points": {"parts": ["aa"]}, "val": {"parts": ["bb"]}}}
    rois = [
        {"recording": "r1", "recording_sha256": "aa"},
        {"recording": "r2", "recording_sha256": "cc"},
        {"recording": "r4", "recording_sha256": "dd"},
    ]
    [said] = _not_held_out(storage, "pfh-svm-all", manifest, rois, "test")
    assert said.startswith(
        "pfh-svm-all's figures are not held out: 2 of the 3 recording(s) of the test split"
    )
    assert "r1, r4" in said and "r2" not in said
    assert _not_held_out(storage, "pfh-svm-all", manifest, rois[1:2], "test") == []
    # nor on another split (sweep 22, D2: a training split's report marked nothing)
    [said] = _not_held_out(storage, "pfh-svm-all", manifest, rois, "train")
    assert "2 of the 3 recording(s) of the train split" in said
