"""Evaluation's figures on hand-made detection rows: metrics rows, intervals, paired comparisons."""

import numpy as np
import pytest

from peduncle import evaluation as E
from peduncle.config import PipelineConfig

GRID = [0.0, 0.5, 1.0]
CFG = PipelineConfig.load(None, ["evaluation.bootstrap_samples=500"])


def det(frame: int, tp: int, fp: int, fn: int, recording: str = "r") -> dict:
    """A point RoI whose counts at the operating threshold (0.5) are tp, fp, fn."""
    flat = {f"{p}_{c}": [0, 0, 0] for p in ("raw", "filtered") for c in ("tp", "fp", "fn")}
    for p in ("raw", "filtered"):
        flat[f"{p}_tp"], flat[f"{p}_fp"], flat[f"{p}_fn"] = (
            [tp + fn, tp, 0],
            [fp + 5, fp, 0],
            [0, fn, tp + fn],
        )
    return {
        "recording": recording,
        "stamp_ns": frame,
        "pepper_index": 0,
        "cultivar": "ducati",
        "n_points": 10,
        "threshold": 0.5,
        "grid": GRID,
        **flat,
    }


def cut(frame: int, ok: bool, heuristic_ok: bool = False) -> dict:
    return {
        "recording": "r",
        "stamp_ns": frame,
        "cut_success": ok,
        "heuristic_cut_success": heuristic_ok,
    }


def test_point_figures_are_the_pooled_f1_at_the_operating_threshold():
    dets = [det(i, tp=3, fp=1, fn=i % 3) for i in range(12)]
    figures, pairs = E.estimates({"m": (dets, [cut(i, i % 2 == 0) for i in range(12)])}, CFG)
    f = figures["m"]
    tp, fp, fn = 36, 12, sum(i % 3 for i in range(12))
    assert f["f1_raw"] == pytest.approx(2 * tp / (2 * tp + fp + fn)) == f["f1_filtered"]
    assert f["cut_success"] == 0.5 and f["heuristic_cut_success"] == 0.0
    assert f["bootstrap_frames"] == 12
    lo, hi = f["f1_raw_ci95"]
    assert lo <= f["f1_raw"] <= hi and hi - lo > 0
    assert pairs == {}
    # the same inputs and seed: the same interval; another seed: another
    assert E.estimates({"m": (dets, [])}, CFG)[0]["m"]["f1_raw_ci95"] == [lo, hi]
    other = PipelineConfig.load(None, ["evaluation.bootstrap_samples=500", "evaluation.seed=1"])
    assert E.estimates({"m": (dets, [])}, other)[0]["m"]["f1_raw_ci95"] != [lo, hi]
    # the same figure as the metrics row's, computed the other way
    row = E.metrics_row(
        [
            {
                **d,
                "is_target": True,
                "model_kind": "k",
                "model_version": "v",
                "pixel_scores": None,
                "pose_position": None,
                "detect_hash": "h",
                "score_seconds": 0.0,
            }
            for d in dets
        ],
        [],
        "ducati",
        "test",
        {"filtered_threshold": 0.5, "validation_filtered_f1": 0.7},
    )
    assert row["raw_f1_at_operating"] == pytest.approx(f["f1_raw"])
    assert row["filtered_f1_at_operating"] == pytest.approx(f["f1_filtered"])
    assert row["filtered_operating_threshold"] == 0.5 and row["validation_filtered_f1"] == 0.7


def test_no_truth_gives_no_cut_figure():
    figures, _ = E.estimates({"m": ([det(0, 1, 0, 0)], [])}, CFG)
    assert figures["m"]["cut_success"] is None and figures["m"]["cut_success_ci95"] is None


def test_intervals_narrow_with_more_frames():
    rng = np.random.default_rng(0)

    def width(n):
        dets = [det(i, int(rng.integers(0, 5)), int(rng.integers(0, 5)), 2) for i in range(n)]
        lo, hi = E.estimates({"m": (dets, [])}, CFG)[0]["m"]["f1_raw_ci95"]
        return hi - lo

    assert width(200) < width(10)


def test_paired_comparison_says_beats_only_when_the_interval_excludes_zero():
    frames = range(30)
    good = [det(i, tp=5, fp=0, fn=1) for i in frames]
    bad = [det(i, tp=1, fp=5, fn=5) for i in frames]
    _, pairs = E.estimates({"a": (good, []), "b": (bad, [])}, CFG)
    p = pairs["a vs b"]["f1_raw"]
    assert p["difference"] > 0 and p["ci95"][0] > 0 and p["verdict"] == "a beats b"
    _, same = E.estimates({"a": (good, []), "b": (list(good), [])}, CFG)
    assert same["a vs b"]["f1_raw"]["ci95"] == [0.0, 0.0]
    assert same["a vs b"]["f1_raw"]["verdict"] == "no clear difference on this trip"
    # noisy, level detectors: no verdict
    rng = np.random.default_rng(1)
    x = [det(i, int(rng.integers(1, 4)), int(rng.integers(0, 3)), 1) for i in frames]
    y = [det(i, int(rng.integers(1, 4)), int(rng.integers(0, 3)), 1) for i in frames]
    _, noisy = E.estimates({"x": (x, []), "y": (y, [])}, CFG)
    lo, hi = noisy["x vs y"]["f1_raw"]["ci95"]
    assert (lo < 0 < hi) == (
        noisy["x vs y"]["f1_raw"]["verdict"] == "no clear difference on this trip"
    )


def test_a_target_the_pepper_detector_missed_is_a_failed_cut():
    d = {
        **det(0, 1, 0, 0),
        "is_target": True,
        "split": "test",
        "pose_position": None,
        "pose_axis": None,
        "heuristic_position": None,
        "heuristic_axis": None,
    }
    truth = {("r", ns): {"cultivar": "ducati"} for ns in (0, 1, 2)}
    truth[("elsewhere", 5)] = {"cultivar": "ducati"}  # a recording not evaluated here
    rows = E.pose_error_rows([d], truth, CFG)
    assert sorted((r["stamp_ns"], r["pepper_index"]) for r in rows) == [
        (0, 0),
        (1, None),
        (2, None),
    ]
    missed = [r for r in rows if r["pepper_index"] is None]
    assert all(not r["has_pose"] and not r["cut_success"] for r in missed)
    assert all(not r["heuristic_cut_success"] and r["split"] == "test" for r in missed)
    # and the intervals count them: 0 cuts of 3 targets, over 3 frames
    figures, _ = E.estimates({"m": ([d], rows)}, CFG)
    assert figures["m"]["cut_success"] == 0.0 and figures["m"]["bootstrap_frames"] == 3
