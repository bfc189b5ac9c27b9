"""The tables (`peduncle.report.tables`): headline.csv, training-set size variants, filter
losses."""

from __future__ import annotations

import csv

from peduncle.report import HEADLINE_COLUMNS
from peduncle.report.tables import csv_bytes, loss_table, size_variants

from .factory import CULTIVARS, MODELS, TRIP


def test_headline_csv(reports):
    with open(reports.csv, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == HEADLINE_COLUMNS
    body = [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]
    assert sorted((r["cultivar"], r["model"]) for r in body) == sorted(
        (c, m) for c in ("all", *CULTIVARS) for m in MODELS
    )
    assert {r["trip"] for r in body} == {TRIP}


def test_csv_missing_values_are_empty_cells():
    lines = csv_bytes([{"trip": TRIP, "model": "m", "raw_ap": None}]).decode().splitlines()
    assert lines[0] == ",".join(HEADLINE_COLUMNS)
    cells = dict(zip(HEADLINE_COLUMNS, lines[1].split(","), strict=True))
    assert cells["trip"] == TRIP and cells["model"] == "m" and cells["raw_ap"] == ""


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
