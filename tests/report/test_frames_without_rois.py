"""A frame in which the pepper detector found no fruit (no RoI, while the recording's other
frames have some) is still one of the trip's frames, and its missed target fruit one of its
targets: the report's counts, its breakdown by site and the trend rows count them, as the
metrics' figures (its labelled pixels false negatives, its target a failed cut) do (sweep 15,
W5: it once dropped out of all three)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from peduncle.report import trends, write_reports
from peduncle.report.tables import NO_SITE, frames_without_rois, site_counts

from .factory import CFG, CULTIVARS, MODELS, TARGETS, TRIP, _key, _row, make_storage

SITE = "cleveland"  # every recording's: the site's row is the trip's


def _trip_with_an_empty_frame(root):
    """The factory's trip, every RoI at one site, with a frames dataset naming each RoI's
    frame and one more frame of a ducati recording in which no fruit was found: its target
    fruit missed (a pose-errors row without a RoI, as evaluation writes it), counted in the
    metrics' figures and in their `truth_targets`, not in their RoI counts."""
    storage = make_storage(root)
    frames = {}
    for c in CULTIVARS:
        rois = storage.read("rois", filter=None).to_pylist()
        rows = [
            {k: v for k, v in r.items() if k not in ("trip", "cultivar")} | {"site": SITE}
            for r in rois
            if r["trip"] == TRIP and r["cultivar"] == c
        ]
        storage.replace("rois", _key("r", TRIP, c), rows, cultivar=c, trip=TRIP)
        frames[c] = sorted({(r["recording"], r["stamp_ns"]) for r in rows})
    recording, last = frames[CULTIVARS[0]][-1]
    empty = (recording, last + 100_000_000)
    for c in CULTIVARS:
        keys = frames[c] + ([empty] if c == CULTIVARS[0] else [])
        rows = [
            _row("frames", recording=r, recording_sha256=_key(c, r), stamp_ns=s, site=SITE)
            for r, s in keys
        ]
        storage.replace("frames", _key("f", TRIP, c), rows, cultivar=c, trip=TRIP)
    for model in MODELS:
        errors = [
            {k: v for k, v in e.items() if k not in ("trip", "model")}
            for e in storage.read("pose_errors").to_pylist()
            if e["trip"] == TRIP and e["model"] == model
        ]
        missed = {**errors[0], "recording": empty[0], "stamp_ns": empty[1], "pepper_index": None}
        missed |= {"cultivar": CULTIVARS[0], "has_pose": False, "missed_positives": 40}
        missed |= {k: None for k in missed if k.endswith(("_mm", "_deg"))}
        missed |= {"cut_success": False, "heuristic_cut_success": False}
        storage.replace(
            "pose_errors", _key("e", TRIP, model), [*errors, missed], trip=TRIP, model=model
        )
        rows = storage.read("metrics").to_pylist()
        mine = [
            {k: v for k, v in r.items() if k not in ("trip", "model")}
            for r in rows
            if r["trip"] == TRIP and r["model"] == model
        ]
        for r in mine:  # the metrics' counts as evaluation makes them: of the RoIs
            n = 1 if r["cultivar"] != "all" else len(CULTIVARS)
            r |= {"frames": n * TARGETS, "targets": n * TARGETS}
            r["truth_targets"] = n * TARGETS + (r["cultivar"] in ("all", CULTIVARS[0]))
        storage.replace("metrics", _key("m", TRIP, model), mine, trip=TRIP, model=model)
    return storage


def test_frame_without_rois_is_counted(tmp_path):
    storage = _trip_with_an_empty_frame(tmp_path)
    paths = write_reports(storage, CFG, TRIP)
    summary = json.loads(Path(paths.summary_json).read_text())
    want = {"all": 2 * TARGETS + 1, CULTIVARS[0]: TARGETS + 1, CULTIVARS[1]: TARGETS}
    with open(paths.csv, newline="") as fh:
        headline = list(csv.DictReader(fh))
    for page, n in want.items():
        entry = summary["cultivars"][page]
        (site,) = entry["by_site"].items()
        name, row = site
        assert name == SITE and (row["frames"], row["targets"]) == (n, n), page
        for model, figures in entry["models"].items():
            assert (figures["frames"], figures["targets"]) == (n, n), (page, model)
            assert figures["truth_targets"] == n
            # the metrics' own counts, of the RoIs
            roi = TARGETS * (2 if page == "all" else 1)
            assert (figures["frames_with_roi"], figures["targets_with_roi"]) == (roi, roi)
            assert figures["bootstrap_frames"] == n
            # the only site's figures are the page's: its missed fruit among them
            at_site = row["models"][model]
            for k in ("bootstrap_frames", "f1_raw", "f1_filtered", "cut_success"):
                assert at_site[k] == figures[k], (page, model, k)
            for k in ("f1_raw_ci95", "f1_filtered_ci95", "cut_success_ci95"):
                assert at_site[k] == figures[k], (page, model, k)
        for r in headline:
            if r["cultivar"] == page:
                assert (r["frames"], r["targets"]) == (str(n), str(n)), (page, r["model"])
    page = Path(paths.html[-1]).read_text()
    assert f"{2 * TARGETS + 1} camera close-ups" in page
    assert re.search(r"the pepper detector missed 1 more such fruit", page)
    # the trend rows count them too
    rows = trends.trend_rows(storage, "test", {})
    for page, n in want.items():
        for model, trip_rows in rows[page].items():
            (r,) = [r for r in trip_rows if r["trip"] == TRIP]
            assert (r["frames"], r["targets"]) == (n, n), (page, model)


def test_missed_frame_of_unknown_site_is_said():
    """Without a frames row naming its site, a frame without RoIs whose target was missed gets
    a row of its own ("no site recorded"), not dropped from the breakdown."""
    roi = {"cultivar": "c", "recording": "r", "stamp_ns": 1, "site": SITE, "is_target": True}
    missed = {"cultivar": "c", "recording": "r", "stamp_ns": 2, "pepper_index": None}
    seen = {**missed, "stamp_ns": 1, "pepper_index": 0}
    errors = [seen, missed]
    no_roi = frames_without_rois([], [roi], errors)
    assert [(f["stamp_ns"], f["site"]) for f in no_roi] == [(2, None)]
    assert site_counts([roi], "all", no_roi, errors) == [
        {"site": SITE, "frames": 1, "rois": 1, "targets": 1},
        {"site": NO_SITE, "frames": 1, "rois": 0, "targets": 1},
    ]


def test_frames_whose_rois_are_lost_are_counted_once(tmp_path):
    """Sweep 18, Z3: a rois part deleted: its frames, counted by the metrics (from their
    detections), were counted again as frames without RoIs (15 frames for a 12-frame trip)."""
    storage = _trip_with_an_empty_frame(tmp_path)
    lost = CULTIVARS[1]
    rois = [r for r in storage.read("rois").to_pylist() if r["cultivar"] == lost]
    splits = [  # build's splits rows, which keep the frames in the test split
        _row("splits", recording=name, split="test") for name in {r["recording"] for r in rois}
    ]
    storage.replace("splits", _key("s", TRIP, lost), splits, cultivar=lost, trip=TRIP)
    files = list((Path(storage.root) / "datasets" / "rois").glob(f"cultivar={lost}/*/*.parquet"))
    assert files
    for f in files:
        f.unlink()
    paths = write_reports(storage, CFG, TRIP)
    summary = json.loads(Path(paths.summary_json).read_text())
    want = {"all": 2 * TARGETS + 1, CULTIVARS[0]: TARGETS + 1, CULTIVARS[1]: TARGETS}
    for page, n in want.items():
        for model, figures in summary["cultivars"][page]["models"].items():
            assert figures["frames"] == n, (page, model)  # before: TARGETS more
    rows = trends.trend_rows(storage, "test", {})
    for page, n in want.items():
        for model, trip_rows in rows[page].items():
            (r,) = [r for r in trip_rows if r["trip"] == TRIP]
            assert r["frames"] == n, (page, model)
