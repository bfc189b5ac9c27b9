"""The tables (`peduncle.report.tables`): headline.csv, training-set size variants, filter
losses, the breakdown by site."""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

from peduncle.report import HEADLINE_COLUMNS, write_reports
from peduncle.report.tables import (
    NO_SITE,
    csv_bytes,
    csv_cell,
    loss_table,
    site_counts,
    site_rows,
    size_variants,
    versions_cell,
)

from .factory import CFG, CULTIVARS, MODELS, TRIP


def test_headline_csv(reports):
    with open(reports.csv, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [*HEADLINE_COLUMNS, "mixed_versions", "not_held_out"]
    body = [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]
    assert sorted((r["cultivar"], r["model"]) for r in body) == sorted(
        (c, m) for c in ("all", *CULTIVARS) for m in MODELS
    )
    assert {r["trip"] for r in body} == {TRIP}
    # figures rounded to what they mean: no 17-digit floats
    text = {"trip", "cultivar", "model", "model_kind", "model_version", "split"}
    text.add("not_held_out")  # "unknown" here: the factory's models are not stored
    numbers = [v for r in body for k, v in r.items() if k not in text and v]
    assert len(numbers) > 100 and all(re.fullmatch(r"\d+(\.\d{1,3})?", v) for v in numbers)
    row = next(r for r in body if r["model"] == "miniinception-all-74f" and r["cultivar"] == "all")
    assert row["filtered_best_f1"] == "0.710" and row["pepper_precision"] == "0.800"
    assert row["pose_cut_point_error_mm_median"] == "5.0" and row["points_per_s"] == "12345"
    assert row["frames"] == "4" and row["train_frames"] == "74"


def test_csv_cells():
    assert csv_cell("filtered_f1_at_operating", 0.1 + 0.2) == "0.300"
    assert csv_cell("raw_recall_at_operating", 2 / 3) == "0.667"
    assert csv_cell("pose_cut_point_error_mm_median", 12.345678) == "12.3"
    assert csv_cell("heuristic_axis_error_deg_median", 7.06) == "7.1"
    assert csv_cell("points_per_s", 12345.678) == "12346" and csv_cell("targets", 4) == "4"
    assert csv_cell("frames_without_truth", 6) == "6"  # a count (sweep 23, E7: "6.000")
    assert csv_cell("model", "pfh-svm-all") == "pfh-svm-all" and csv_cell("raw_ap", None) == ""


def test_csv_missing_values_are_empty_cells():
    lines = csv_bytes([{"trip": TRIP, "model": "m", "raw_ap": None}]).decode().splitlines()
    columns = [*HEADLINE_COLUMNS, "mixed_versions", "not_held_out"]
    assert lines[0] == ",".join(columns)
    cells = dict(zip(columns, lines[1].split(","), strict=True))
    assert cells["trip"] == TRIP and cells["model"] == "m" and cells["raw_ap"] == ""
    assert cells["mixed_versions"] == ""


def test_csv_says_a_row_pools_two_versions():
    # sweep 10, R5: the page and summary.json said so, the spreadsheet did not
    versions = {"v1": ["ducati"], "v2": ["mercuno"]}
    row = {"trip": TRIP, "model": "pfh-svm-all", "mixed_versions": versions_cell(versions)}
    (cells,) = csv.DictReader(io.StringIO(csv_bytes([row]).decode()))
    assert cells["mixed_versions"] == "v1: ducati; v2: mercuno"


def _model(name: str, train_frames: int | None, f1: float = 0.5) -> dict:
    return {
        "model": name,
        "train_frames": train_frames,
        "raw_best_f1": f1 / 2,
        "filtered_best_f1": f1,
        "raw_f1_at_operating": f1 / 3,
        "filtered_f1_at_operating": f1 * 0.9,
        "pose_cut_success_rate": None,
    }


def test_size_variants_group_by_kind_and_cultivar():
    models = [
        _model("miniinception-ducati", 30),  # the plain model beside its variants
        _model("miniinception-ducati-10f", None),  # frames from the name
        _model("miniinception-all-41f", 41),
        _model("pfh-svm-all", 24),  # no variant of it: not a size comparison
        _model("no-such-kind-5f", 5),  # not a model name: left out
    ]
    rows = size_variants(models)
    assert [(r["group"], r["model"], r["train_frames"]) for r in rows] == [
        ("MiniInception (all)", "miniinception-all-41f", 41),
        ("MiniInception (ducati)", "miniinception-ducati-10f", 10),
        ("MiniInception (ducati)", "miniinception-ducati", 30),
    ]
    assert size_variants([_model("pfh-svm-all", 24)]) == []
    # the figures at the validation thresholds lead, the grid's best beside them as a bound
    r = rows[0]
    assert (r["raw_f1"], r["filtered_f1"], r["oracle_filtered_f1"]) == (0.5 / 3, 0.45, 0.5)


def test_loss_table_counts_points_left_per_step():
    dets = [
        {
            "model": "m",
            "n_points": 10,
            "survivors": {"threshold": 8, "depth": 8, "not_pepper": 4, "in_box": 0, "cluster": 0},
        },
        {"model": "m", "n_points": 0, "survivors": {}},  # no depth: not counted
        {"model": "other", "n_points": 5, "survivors": {}},
    ]
    (row,) = loss_table(dets, [{"model": "m"}])
    assert row["rois"] == 1
    assert [(s["points"], s["kept"]) for s in row["steps"]] == [
        (10, None),
        (8, 0.8),
        (8, 1.0),
        (4, 0.5),
        (0, 0.0),
        (0, None),
    ]


def test_site_counts_and_rows():
    rois = [
        {"cultivar": "a", "recording": "r0", "stamp_ns": 1, "site": "north", "is_target": True},
        {"cultivar": "a", "recording": "r0", "stamp_ns": 1, "site": "north", "is_target": False},
        {"cultivar": "a", "recording": "r1", "stamp_ns": 2, "site": None, "is_target": True},
        {"cultivar": "b", "recording": "r2", "stamp_ns": 3, "site": "north", "is_target": True},
    ]
    assert site_counts(rois, "a") == [
        {"site": NO_SITE, "frames": 1, "rois": 1, "targets": 1},
        {"site": "north", "frames": 1, "rois": 2, "targets": 1},
    ]
    assert site_counts(rois, "all")[1] == {"site": "north", "frames": 2, "rois": 3, "targets": 2}
    models = [{"model": "pfh-svm-all", "model_kind": "pfh-svm"}]
    figures = {"north": {"pfh-svm-all": {"f1_raw": 0.5, "f1_raw_ci95": [0.4, 0.6], "other": 1}}}
    rows = site_rows(site_counts(rois, "a"), figures, models)
    (none,), (north,) = (r["models"] for r in rows)
    assert none["f1_raw"] is None and none["cut_success_ci95"] is None  # no detections there
    assert north["f1_raw"] == 0.5 and north["f1_raw_ci95"] == [0.4, 0.6] and "other" not in north
    assert north["system"] == "PFH-SVM — pfh-svm-all"


def test_site_breakdown_on_the_page_and_in_the_summary(reports):
    summary = json.loads(Path(reports.summary_json).read_text())
    assert summary["sites"] == ["north", "south"]
    by_site = summary["cultivars"]["ducati"]["by_site"]
    assert {s: (v["frames"], v["rois"], v["targets"]) for s, v in by_site.items()} == {
        "north": (1, 1, 1),
        "south": (3, 3, 3),
    }
    # north: its one target found, south: one of three (the factory's detections)
    cuts = {s: v["models"]["pfh-svm-all"]["cut_success"] for s, v in by_site.items()}
    assert cuts == {"north": 1.0, "south": 1 / 3}
    assert summary["cultivars"]["all"]["by_site"]["south"]["frames"] == 6
    html = Path(reports.html[0]).read_text()
    section = html[html.index('<section id="sites">') : html.index('<section id="figures">')]
    assert section.count('rowspan="3">north</td>') == 1 and 'rowspan="3">south</td>' in section
    assert "100% [100-100%]" in section and "33%" in section
    assert "Not broken down by site" in section  # and why


def test_headline_csv_names_the_versions_a_row_pools(tmp_path):
    # sweep 10, R5: mercuno detected again with another version of a model: the all-cultivars
    # row pools both; the page and summary.json said so, headline.csv did not
    from .factory import _key, make_storage  # a storage of its own: the fixtures' stay as made

    storage = make_storage(tmp_path)
    model = next(iter(MODELS))
    where = {"cultivar": "mercuno", "trip": TRIP}
    rows = [
        {**d, "model_version": "v-newer"}
        for d in storage.read("detections").to_pylist()
        if d["model"] == model and d["trip"] == TRIP and d["cultivar"] == "mercuno"
    ]
    for d in rows:
        for k in ("cultivar", "trip", "model"):
            d.pop(k)
    storage.replace("detections", _key("d", TRIP, "mercuno", model), rows, **where, model=model)
    paths = write_reports(storage, CFG, TRIP)
    with open(paths.csv, newline="") as fh:
        body = list(csv.DictReader(fh))
    pooled = {(r["cultivar"], r["model"]): r["mixed_versions"] for r in body}
    assert pooled[("all", model)] == f"v-newer: mercuno; v{_key(model)[:12]}: ducati"
    other = next(m for m in MODELS if m != model)
    assert pooled[("mercuno", model)] == "" and pooled[("all", other)] == ""
