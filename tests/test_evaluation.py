"""Evaluation's figures on hand-made detection rows: metrics rows, intervals, paired comparisons."""

import json
from types import SimpleNamespace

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
        "cultivar": "ducati",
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


def pixel_det(frame: int, tp: int, fp: int, fn: int) -> dict:
    """A colour-only RoI: pixel counts in raw_*, no points, no filtered counts."""
    d = det(frame, tp, fp, fn)
    return {**d, "n_points": 0, "filtered_tp": None, "filtered_fp": None, "filtered_fn": None}


def test_colour_only_rois_get_a_pixel_f1_with_an_interval():
    dets = [pixel_det(i, tp=4, fp=2, fn=i % 3) for i in range(10)]
    f = E.estimates({"m": (dets, [])}, CFG)[0]["m"]
    tp, fp, fn = 40, 20, sum(i % 3 for i in range(10))
    assert f["f1_pixel"] == pytest.approx(2 * tp / (2 * tp + fp + fn))
    lo, hi = f["f1_pixel_ci95"]
    assert lo <= f["f1_pixel"] <= hi and hi > lo
    # no point RoI: no point F1 (not a 0 with a [0, 0] interval)
    assert f["f1_raw"] is None and f["f1_filtered"] is None and f["f1_raw_ci95"] is None
    # point RoIs: no pixel F1
    assert E.estimates({"m": ([det(0, 1, 0, 0)], [])}, CFG)[0]["m"]["f1_pixel"] is None


def test_frames_without_a_labelled_peduncle_have_no_f1_not_zero():
    rows = [
        {
            **pixel_det(i, tp=0, fp=3, fn=0),
            "is_target": True,
            "model_kind": "miniinception",
            "model_version": "v",
            "pixel_scores": [0.9],
            "pose_position": None,
            "detect_hash": "h",
            "score_seconds": 0.0,
        }
        for i in range(3)
    ]
    row = E.metrics_row(rows, [], "greenhouse", "test", {})
    assert row["pixel_positives"] == 0 and row["pixel_rois"] == 3
    assert row["pixel_best_f1"] is None and row["pixel_ap"] is None
    assert row["pixel_f1_at_operating"] is None and row["pixel_precision_at_operating"] == 0.0
    assert row["points_per_s"] is None  # no point scored: no throughput (was 0.0)
    assert E.estimates({"m": (rows, [])}, CFG)[0]["m"]["f1_pixel"] is None


def test_no_detection_at_the_operating_threshold_has_no_precision():
    # sweep 8: headline.csv showed precision 1.000 at a threshold where nothing was detected
    extra = {"is_target": True, "model_kind": "k", "model_version": "v", "pixel_scores": None}
    extra.update(pose_position=None, detect_hash="h", score_seconds=0.0)
    rows = [{**det(i, tp=0, fp=0, fn=2), **extra} for i in range(3)]
    row = E.metrics_row(rows, [], "ducati", "test", {})
    assert row["raw_precision_at_operating"] is None and row["raw_recall_at_operating"] == 0.0
    assert row["raw_precision"][0] < 1.0 and row["raw_precision"][1] == 1.0  # the curve: sklearn's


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


def test_a_model_run_on_some_frames_is_compared_over_the_frames_both_have():
    # `detect --cultivar` of one model: once the pair set its figure on 10 frames against the
    # other's on 30 (a "beat" b on frames b alone was scored on), and a's interval resampled all 30
    a = [det(i, tp=5, fp=0, fn=1) for i in range(10)]
    b = a + [det(i, tp=1, fp=5, fn=5) for i in range(10, 30)]
    figures, pairs = E.estimates({"a": (a, []), "b": (b, [])}, CFG)
    assert figures["a"]["bootstrap_frames"] == 10 and figures["b"]["bootstrap_frames"] == 30
    assert figures["a"] == E.estimates({"a": (a, [])}, CFG)[0]["a"]
    p = pairs["a vs b"]["f1_raw"]
    assert p["frames"] == 10 and p["difference"] == 0.0 and p["ci95"] == [0.0, 0.0]
    assert p["verdict"] == "no clear difference on this trip"
    # no frame in common: no comparison
    c = [det(i, tp=5, fp=0, fn=1) for i in range(40, 50)]
    assert "a vs c" not in E.estimates({"a": (a, []), "c": (c, [])}, CFG)[1]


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


def test_a_missed_targets_peduncle_pixels_are_false_negatives():
    found = {**det(0, tp=4, fp=0, fn=0), "is_target": True, "split": "test"}
    dets = [{**found, **dict.fromkeys(["pose_position", "pose_axis"])}]
    dets[0].update(heuristic_position=None, heuristic_axis=None)
    truth = {("r", 0): {"cultivar": "ducati"}, ("r", 1): {"cultivar": "ducati"}}
    assert E.missed_targets(dets, truth) == [("r", 1)]
    rows = E.pose_error_rows(dets, truth, CFG, {("r", 1): 4})
    missed = [r for r in rows if r["pepper_index"] is None]
    assert [r["missed_positives"] for r in missed] == [4]
    # 4 found, 4 missed: recall 0.5 at the operating threshold, in the row and the estimate
    figures, _ = E.estimates({"m": (dets, rows)}, CFG)
    assert figures["m"]["f1_raw"] == pytest.approx(2 * 4 / (2 * 4 + 4))
    row = E.metrics_row(
        [
            {
                **d,
                "model_kind": "k",
                "model_version": "v",
                "pixel_scores": None,
                "detect_hash": "h",
                "score_seconds": 0.0,
            }
            for d in dets
        ],
        rows,
        "ducati",
        "test",
        {},
    )
    assert row["raw_recall"][1] == 0.5 and row["filtered_f1_at_operating"] == pytest.approx(2 / 3)
    assert row["truth_targets"] == 2 and row["pose_cut_success_rate"] == 0.0


def box(x0, y0, x1, y1, **extra) -> dict:
    return {"x0": x0, "y0": y0, "x1": x1, "y1": y1, **extra}


def test_box_iou():
    assert E.box_iou(box(0, 0, 10, 10), box(0, 0, 10, 10)) == 1.0
    assert E.box_iou(box(0, 0, 10, 10), box(5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert E.box_iou(box(0, 0, 10, 10), box(10, 0, 20, 10)) == 0.0  # half-open: touching


def test_pepper_detector_counts_match_fruit_one_to_one():
    def roi(frame, b):
        return {"recording": "r", "stamp_ns": frame, "pepper_box": b}

    truth = {
        ("r", 0): {"fruit_boxes": [box(0, 0, 10, 10, pixels=80), box(20, 0, 30, 10, pixels=90)]},
        ("r", 1): {"fruit_boxes": [box(0, 0, 10, 10, pixels=80)]},
        ("other", 0): {"fruit_boxes": [box(0, 0, 10, 10, pixels=80)]},  # not evaluated here
    }
    rois = [
        roi(0, box(0, 0, 10, 11)),  # matches the first fruit
        roi(0, box(1, 0, 10, 10)),  # the same fruit again: one to one, so a false positive
        roi(0, box(50, 50, 60, 60)),  # nothing there
        roi(1, box(0, 0, 10, 10)),
    ]
    c = E.pepper_counts(rois, truth, 0.5)
    assert (c.tp, c.fp, c.fn) == (2, 2, 1)  # the second fruit of frame 0 is missed
    assert E.pepper_counts(rois, truth, 0.95).tp == 1  # (0, 0, 10, 11) is IoU 0.91
    assert E.pepper_counts(rois, {("r", 0): {"fruit_boxes": None}}, 0.5) is None


@pytest.fixture(scope="module")
def evaluated(sim_trip, tmp_path_factory):
    """The tiny trip (training data) and a held-out trip of two cultivars (forced to the test
    split), a tiny PFH-SVM trained on the first, detected and evaluated on both."""
    from peduncle import build as B
    from peduncle import detect as D
    from peduncle import train as T
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.sim.trip import TripSpec, write_trip
    from peduncle.storage import Storage

    held_out = tmp_path_factory.mktemp("held-out")
    spec = TripSpec(("ducati", "mercuno"), recordings=1, frames_per_recording=2, seed=11)
    write_trip(held_out, TripSpec(**{**spec.__dict__, "date": "2026-03-09"}))
    storage = Storage(tmp_path_factory.mktemp("evaluation-storage"))
    cfg = PipelineConfig.load(None, ["svm.c_grid=[10.0]", "svm.gamma_grid=[0.1]"])
    for trip, split in ((sim_trip, None), (held_out, "test")):
        opts = IngestOptions(annotations=str(trip / "annotations"))
        ingest_paths([trip / "recordings"], storage, opts)
        B.build(storage, cfg, fruit_labels=sim_trip / "ground_truth", forced_split=split)
        E.ingest_ground_truth(storage, trip / "ground_truth", cfg)
    ref = T.train("pfh-svm", storage, cfg).name
    D.detect(storage, ref, cfg)
    return storage, cfg, ref


def test_fresh_pfh_svm_detections_are_not_called_stale(evaluated, tmp_path):
    """Sweep 12: evaluate said every PFH-SVM recording was "rebuilt ... since they were
    detected" right after detect: it hashed the manifest's raw decision-value threshold, detect
    the 0..1 one."""
    import shutil
    from pathlib import Path

    from peduncle import artefacts
    from peduncle import detect as D
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    manifest = Path(artefacts.resolve(copy, ref)) / artefacts.MANIFEST
    m = json.loads(manifest.read_text())
    m["validation"]["threshold"] = -0.3  # a decision value, as SVMs choose it (0.43 on 0..1)
    manifest.write_text(json.dumps(m))
    D.detect(copy, ref, cfg)  # with the threshold on its 0..1 scale
    said: list[str] = []
    E.evaluate(copy, cfg, on_warning=said.append)
    assert not [w for w in said if "since they were detected" in w], said


def test_targets_of_a_recording_without_any_roi_are_missed_not_left_out(evaluated, tmp_path):
    """Sweep 12: a recording in which the pepper detector found no fruit (no RoI, so no
    detection) was left out of the figures: its truth targets uncounted, cut success higher."""
    import shutil

    from peduncle.detect import part_key
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    rows = lambda: {  # noqa: E731
        (r["trip"], r["cultivar"]): r for r in E.evaluate(copy, cfg) if r["model"] == ref
    }
    before = rows()
    test = [r for r in copy.read("rois").to_pylist() if r["split"] == "test"]
    victim = test[0]  # its recording's RoIs gone: as if the pepper detector found nothing
    sha, where = victim["recording_sha256"], (victim["trip"], "all")
    for name, key in (("rois", sha), ("points", sha), ("detections", part_key(sha, ref))):
        copy.delete_key(name, key)
    after = rows()
    assert after[where]["truth_targets"] == before[where]["truth_targets"] > 0
    assert after[where]["pose_cut_success_rate"] <= before[where]["pose_cut_success_rate"]


def test_detections_of_a_recording_moved_out_of_the_trip_are_not_scored(evaluated, tmp_path):
    """Sweep 14, V7: a recording moved to another trip (`ingest --trip`) was still scored in
    its old trip, and the only warning blamed the truth's coverage."""
    import shutil

    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.sim.trip import TripSpec, write_trip
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    spec = TripSpec(("ducati", "mercuno"), recordings=1, frames_per_recording=2, seed=11)
    write_trip(tmp_path / "held", TripSpec(**{**spec.__dict__, "date": "2026-03-09"}))
    [ducati] = (tmp_path / "held" / "recordings").glob("ducati*.mcap")
    [s] = ingest_paths([ducati], copy, IngestOptions(trip="moved"))
    assert s.ok and any("moved from ducati/2026-03-09" in n for n in s.notes)
    heard: list[str] = []
    rows = E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert {r["cultivar"] for r in rows} == {"mercuno", "all"}  # before: ducati too
    said = " ".join(heard)
    assert "whose frames moved to another trip" in said and "(now in moved)" in said
    assert "whose frames are gone (moved to another trip, or replaced)" in said


def test_truth_of_replaced_bytes_is_not_scored_against_the_new_frames(evaluated, tmp_path):
    """Sweep 13, U1: new bytes under a stored name kept the old bytes' truth, at stamps that
    match none of the frames: every target was scored as missed (recall 0.0), unsaid."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    rows = copy.read("ground_truth").to_pylist()
    victim = next(r for r in rows if r["trip"] == "2026-03-09")
    mine = [r for r in rows if (r["trip"], r["recording"]) == (victim["trip"], victim["recording"])]
    key = E._key("truth", victim["cultivar"], victim["trip"], victim["recording"])
    shifted = [
        {k: v for k, v in r.items() if k not in ("cultivar", "trip")}
        | {"stamp_ns": r["stamp_ns"] + 1_000_000_000}
        for r in mine
    ]
    copy.replace("ground_truth", key, shifted, cultivar=victim["cultivar"], trip=victim["trip"])
    said: list[str] = []
    out = {(r["trip"], r["cultivar"]): r for r in E.evaluate(copy, cfg, on_warning=said.append)}
    assert any(
        f"ground truth of {len(mine)} frame(s) of recording {victim['recording']} matches none" in w
        for w in said
    ), said
    assert out[(victim["trip"], victim["cultivar"])]["truth_targets"] == 0  # not "all missed"


def test_a_ground_truth_folder_that_is_not_one_is_bad_input(evaluated, tmp_path):
    # once: EvaluationError ("no Parquet files in ..."), which the command line exits 1 for, as
    # for a run that could not finish; a path given wrong is bad input (exit 2)
    storage, cfg, _ = evaluated
    with pytest.raises(FileNotFoundError, match=r"ground truth .*nowhere: no such directory"):
        E.ingest_ground_truth(storage, tmp_path / "nowhere", cfg)
    (tmp_path / "a-file").write_text("")
    with pytest.raises(NotADirectoryError, match=r"ground truth .*a-file: not a directory"):
        E.ingest_ground_truth(storage, tmp_path / "a-file", cfg)
    with pytest.raises(E.EvaluationError, match="no Parquet files"):  # a folder, but empty
        E.ingest_ground_truth(storage, tmp_path, cfg)


def test_evaluate_scores_only_the_split_asked_for(evaluated):
    storage, cfg, ref = evaluated
    rows = E.evaluate(storage, cfg)  # evaluation.split = test: the held-out trip only
    assert {r["trip"] for r in rows} == {"2026-03-09"}
    assert {r["cultivar"] for r in rows} == {"all", "ducati", "mercuno"}
    everything = PipelineConfig.load(None, ["evaluation.split=all"])
    assert {r["trip"] for r in E.evaluate(storage, everything)} == {"2026-03-02", "2026-03-09"}
    # a split with nothing in it: the rows written for it earlier are dropped
    train_only = PipelineConfig.load(None, ["evaluation.split=train"])
    assert {r["trip"] for r in E.evaluate(storage, train_only)} == {"2026-03-02"}
    stored = storage.read("metrics").to_pylist()
    assert {(r["trip"], r["split"]) for r in stored} == {
        ("2026-03-09", "test"),
        ("2026-03-02", "all"),
        ("2026-03-09", "all"),
        ("2026-03-02", "train"),
    }


def test_evaluate_matches_each_target_to_its_frames_truth(evaluated):
    storage, cfg, ref = evaluated
    E.evaluate(storage, cfg)
    errors = [e for e in storage.read("pose_errors").to_pylist() if e["split"] == "test"]
    truth = storage.read("ground_truth").to_pylist()
    held_out = {(t["recording"], t["stamp_ns"]) for t in truth if t["trip"] == "2026-03-09"}
    assert {(e["recording"], e["stamp_ns"]) for e in errors} == held_out  # one row per target
    by_frame = {(t["recording"], t["stamp_ns"]): t for t in truth}
    for e in errors:
        if e["has_pose"]:  # the error is measured against this frame's own centreline
            t = by_frame[e["recording"], e["stamp_ns"]]
            assert e["centreline_error_mm"] < 1000 * np.ptp(np.reshape(t["centreline"], (-1, 3)))
    rows = storage.read("metrics").to_pylist()
    row = next(r for r in rows if r["cultivar"] == "all" and r["split"] == "test")
    assert row["truth_targets"] == len(held_out)
    assert row["pepper_tp"] > 0 and 0 < row["pepper_recall"] <= 1 and row["pepper_precision"] > 0
    assert all(len(t["fruit_boxes"]) >= 1 for t in truth)  # every frame shows its target


def test_a_missed_targets_pixels_inside_another_roi_are_not_counted_twice(evaluated):
    storage, _, _ = evaluated
    frames = storage.read("frames", columns=["recording", "stamp_ns", "trip"]).to_pylist()
    # the first frame whose target peduncle shows (leaves hide some)
    for frame in frames:
        key = (frame["recording"], frame["stamp_ns"])
        alone = E.labelled_positives(storage, frame["trip"], [key], [])[key]
        if alone > 0:
            break
    assert alone > 0
    whole = {"x0": 0, "y0": 0, "x1": 10_000, "y1": 10_000}
    covered = E.labelled_positives(
        storage, frame["trip"], [key], [{"recording": key[0], "stamp_ns": key[1], "roi_box": whole}]
    )
    assert covered[key] == 0


def test_evaluate_refuses_counts_over_different_grids(evaluated, tmp_path):
    import shutil

    from peduncle import detect as D
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    rows = [r for r in copy.read("detections").to_pylist() if r["trip"] == "2026-03-09"]
    part = [r for r in rows if r["recording"] == rows[0]["recording"]]  # one of its two
    for r in part:  # as if detected by another model version, with other thresholds
        r["grid"] = [*r["grid"], 0.123]
        for c in ("raw_tp", "raw_fp", "raw_fn", "filtered_tp", "filtered_fp", "filtered_fn"):
            if r[c] is not None:
                r[c] = [*r[c], 0]
    first = part[0]
    partition = {k: first[k] for k in ("cultivar", "trip", "model")}
    copy.replace("detections", D.part_key(first["recording_sha256"], ref), part, **partition)
    with pytest.raises(E.EvaluationError, match="different model versions"):
        E.evaluate(copy, PipelineConfig.load(None, ["evaluation.split=all"]))


def test_a_cultivar_without_detections_is_said_not_dropped_silently(evaluated, tmp_path):
    import shutil

    from peduncle import detect as D
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    held = [r for r in copy.read("detections").to_pylist() if r["trip"] == "2026-03-09"]
    gone = {r["recording_sha256"] for r in held if r["cultivar"] == "mercuno"}
    for sha in gone:  # as if mercuno's points were lost and detect skipped it
        assert copy.delete_key("detections", D.part_key(sha, ref)) == 1
    heard = []
    rows = E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert {r["cultivar"] for r in rows} == {"all", "ducati"}
    assert len(heard) == 1 and "cultivar mercuno" in heard[0] and "no detections" in heard[0]


def test_metrics_of_a_trip_left_without_detections_are_dropped(evaluated, tmp_path):
    import shutil

    from peduncle import detect as D
    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    everything = PipelineConfig.load(None, ["evaluation.split=all"])
    E.evaluate(copy, everything)
    trips = lambda: {r["trip"] for r in copy.read("metrics").to_pylist()}  # noqa: E731
    assert trips() == {"2026-03-02", "2026-03-09"}
    for r in copy.read("detections").to_pylist():  # as if its recordings moved to another trip
        if r["trip"] == "2026-03-09":
            copy.delete_key("detections", D.part_key(r["recording_sha256"], ref))
    E.evaluate(copy, everything)
    assert trips() == {"2026-03-02"}  # before: the moved trip's figures stayed, reported
    with pytest.raises(E.EvaluationError, match="no detections of trip '2026-03-09'"):
        E.evaluate(copy, everything, trip="2026-03-09")


def test_pose_errors_are_committed_before_their_metrics(evaluated, tmp_path, monkeypatch):
    """An interrupted evaluate must not leave a metrics part (what `trips` and the report take
    as done) without its pose errors."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(tmp_path / "copy")
    shutil.copytree(storage.root, copy.root)
    order = []
    real = Storage.replace

    def spy(self, name, key, rows, **partition):
        order.append((name, key))
        return real(self, name, key, rows, **partition)

    monkeypatch.setattr(Storage, "replace", spy)
    E.evaluate(copy, cfg)
    keys = {k for n, k in order if n == "metrics"}
    assert keys
    for k in keys:
        assert order.index(("pose_errors", k)) < order.index(("metrics", k))


def rewrite_detections(storage, ref: str, rows: list[dict]) -> None:
    """Replace one recording's detections part of model `ref` with `rows`."""
    from peduncle import detect as D

    first = rows[0]
    storage.replace(
        "detections",
        D.part_key(first["recording_sha256"], ref),
        rows,
        cultivar=first["cultivar"],
        trip=first["trip"],
        model=ref,
    )


def test_stale_or_mixed_detections_are_said(evaluated, tmp_path):
    """Before: evaluate after a rebuild (without detecting again), or over two model versions,
    wrote the old or mixed figures with no word."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    heard = []
    E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert heard == []  # fresh detections: nothing to say
    rois = [r for r in copy.read("rois").to_pylist() if r["trip"] == "2026-03-09"]
    sha = sorted({r["recording_sha256"] for r in rois})[0]
    mine = [{**r, "build_hash": "0" * 16} for r in rois if r["recording_sha256"] == sha]
    copy.replace("rois", sha, mine, cultivar=mine[0]["cultivar"], trip="2026-03-09")  # rebuilt
    E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    rebuilt, stale = sorted(heard, key=lambda h: "its build is stale" in h)
    assert "rebuilt" in rebuilt and mine[0]["recording"] in rebuilt
    # the faked hash is not the one a build gives now either: the build is stale too
    assert "trip 2026-03-09: its build is stale (1 recording(s)" in stale
    dets = [r for r in copy.read("detections").to_pylist() if r["recording_sha256"] == sha]

    rewrite_detections(copy, ref, [{**d, "model_version": "vother"} for d in dets])
    heard.clear()
    E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert any("2 model versions are mixed" in h for h in heard), heard


def test_ground_truth_of_some_cultivars_only_is_said(evaluated, tmp_path):
    """Before: the all-cultivar cut success was ducati's alone, unflagged."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    truth = [r for r in copy.read("ground_truth").to_pylist() if r["trip"] == "2026-03-09"]
    for rec in {r["recording"] for r in truth if r["cultivar"] == "mercuno"}:
        assert copy.delete_key("ground_truth", E._key("truth", "mercuno", "2026-03-09", rec)) == 1
    heard = []
    E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert any("covers cultivar(s) ducati only, not mercuno" in h for h in heard), heard


def test_frames_scored_without_truth_are_said_and_counted(evaluated, tmp_path):
    """Sweep 22, D1: a late recording evaluated without its truth (or a truth part lost): its
    frames counted in `frames`, its targets left out of cut success, nothing said."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    trip = "2026-03-09"
    rows = [
        r
        for r in copy.read("ground_truth").to_pylist()
        if (r["trip"], r["cultivar"]) == (trip, "ducati")
    ]
    first = min(r["stamp_ns"] for r in rows)  # the truth of its recording's first frame alone
    key = E._key("truth", "ducati", trip, rows[0]["recording"])
    copy.replace(
        "ground_truth",
        key,
        [r for r in rows if r["stamp_ns"] == first],
        cultivar="ducati",
        trip=trip,
    )
    heard = []
    out = E.evaluate(copy, cfg, trip=trip, on_warning=heard.append)
    said = [h for h in heard if "have no ground truth" in h]
    assert said == [
        f"trip {trip}, model {out[0]['model']}: 1 frame(s) of 1 recording(s) have no ground truth "
        f"({rows[0]['recording']}): pose errors and cut success leave them out; evaluate "
        "--ground-truth with their truth to count them"
    ], heard
    by = {r["cultivar"]: r for r in out}
    assert (by["ducati"]["frames"], by["ducati"]["frames_without_truth"]) == (2, 1)
    assert (by["mercuno"]["frames"], by["mercuno"]["frames_without_truth"]) == (2, 0)
    assert (by["all"]["frames"], by["all"]["frames_without_truth"]) == (4, 1)


def test_a_recording_whose_frames_part_is_lost_is_said_by_build_and_evaluate(evaluated, tmp_path):
    """Sweep 22, D4: a held-out recording's frames part deleted: build said "3 stale parts
    removed", evaluate and the report scored a smaller trip, nothing named the recording."""
    import shutil

    from peduncle import build as B
    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    trip = "2026-03-09"
    (gone,) = [
        r
        for r in copy.read(
            "frames", columns=["cultivar", "trip", "recording", "recording_sha256"]
        ).to_pylist()
        if (r["trip"], r["cultivar"]) == (trip, "ducati")
    ][:1]
    assert copy.delete_key("frames", gone["recording_sha256"]) == 1
    plan = B.plan_build(copy, cfg)
    name = f"ducati/{trip}/{gone['recording']}"
    assert plan.lost == [name]
    (said,) = [w for w in B.plan_warnings(copy, plan, None) if "no frames stored" in w]
    assert said.startswith(
        f"1 recording(s) built before have no frames stored any more, under their bytes or their name ({name}:"
    )
    B.build(copy, cfg)
    assert B.plan_build(copy, cfg).lost == []  # said once: its parts are gone
    heard = []
    E.evaluate(copy, cfg, trip=trip, on_warning=heard.append)
    assert any(
        f"ground truth is stored for 1 recording(s) without frames in the trip ({gone['recording']}:"
        in h
        for h in heard
    ), heard


def test_test_figures_of_recordings_the_model_was_trained_on_are_said(evaluated, tmp_path):
    """Sweep 3, G13: a storage whose test trip holds the bytes a model was trained on (its models
    folder shared with the storage it was trained in, or the trip re-ingested there under another
    name) got held-out figures from training data without a word."""
    import shutil

    from peduncle.storage import Storage

    storage, cfg, ref = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    trained = [r for r in copy.read("detections").to_pylist() if r["trip"] == "2026-03-02"]
    # as another storage's build put the same recording in its test split
    rewrite_detections(copy, ref, [{**d, "split": "test"} for d in trained])
    heard = []
    E.evaluate(copy, cfg, trip="2026-03-02", on_warning=heard.append)
    assert any("1 of the 1 test recording(s) were in this model's training" in h for h in heard)
    assert trained[0]["recording"] in "".join(heard)
    heard.clear()
    E.evaluate(copy, cfg, trip="2026-03-09", on_warning=heard.append)
    assert heard == []  # the genuine held-out trip: nothing to say


def test_a_truth_file_of_some_frames_keeps_the_truth_of_the_others(evaluated, sim_trip, tmp_path):
    """Sweep 5, K2: truth parts are per recording, so a file holding 1 of its 3 frames replaced
    the recording's whole truth: the other frames' truth deleted, cut success over 1 target."""
    import shutil

    import pyarrow.parquet as pq

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    columns = ["trip", "recording", "stamp_ns"]
    before = copy.read("ground_truth", columns=columns).to_pylist()
    some = tmp_path / "some"
    some.mkdir()
    for path in (sim_trip / "ground_truth").glob("*.parquet"):
        pq.write_table(pq.read_table(path).slice(0, 1), some / path.name)  # one frame each
    assert E.ingest_ground_truth(copy, some, cfg) >= 1
    after = copy.read("ground_truth", columns=columns).to_pylist()
    key = lambda r: (r["trip"], r["recording"], r["stamp_ns"])  # noqa: E731
    assert sorted(map(key, after)) == sorted(map(key, before))  # before: the others' truth gone


def test_two_truth_files_of_the_same_frames_count_once_or_are_refused(
    evaluated, sim_trip, tmp_path
):
    """Sweep 13, U3: a copy of a truth file counted its frames twice ("9 frames" for 6), and a
    copy that disagrees (radius x3) replaced the truth, unsaid."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    folder = shutil.copytree(sim_trip / "ground_truth", tmp_path / "truth")
    [first, *_] = sorted(folder.glob("*.parquet"))
    frames = E.ingest_ground_truth(copy, folder, cfg)
    stored = copy.read("ground_truth").num_rows
    shutil.copy(first, folder / "zz_copy.parquet")
    assert E.ingest_ground_truth(copy, folder, cfg) == frames  # before: the copy's rows again
    t = pq.read_table(first)
    radius = pa.compute.multiply(t.column("peduncle_radius_m"), 3.0)
    t = t.set_column(t.schema.get_field_index("peduncle_radius_m"), "peduncle_radius_m", radius)
    pq.write_table(t, folder / "zz_copy.parquet")
    with pytest.raises(E.EvaluationError, match=f"{first.name} and zz_copy.parquet disagree on it"):
        E.ingest_ground_truth(copy, folder, cfg)
    # sweep 14, V1: the same with another cultivar value, or the rows twice in one file
    other = t.set_column(
        t.schema.get_field_index("cultivar"), "cultivar", pa.array(["Ducati"] * t.num_rows)
    )
    pq.write_table(other, folder / "zz_copy.parquet")
    with pytest.raises(E.EvaluationError, match="disagree"):
        E.ingest_ground_truth(copy, folder, cfg)
    (folder / "zz_copy.parquet").unlink()
    pq.write_table(pa.concat_tables([pq.read_table(first), other]), first)
    with pytest.raises(E.EvaluationError, match=f"{first.name} gives it twice, with different"):
        E.ingest_ground_truth(copy, folder, cfg)
    assert copy.read("ground_truth").num_rows == stored


def test_truth_that_changes_drops_the_figures_scored_against_the_old(evaluated, sim_trip, tmp_path):
    """Sweep 5, K1: new truth for a trip left every model's metrics (and reports) of the old
    truth; re-evaluating one model set two truths side by side on one page."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    everything = PipelineConfig.load(None, ["evaluation.split=all"])
    E.evaluate(copy, everything)
    trips = lambda: {r["trip"] for r in copy.read("metrics", columns=["trip"]).to_pylist()}  # noqa: E731
    assert "2026-03-02" in trips()
    E.ingest_ground_truth(copy, sim_trip / "ground_truth", cfg)  # the same truth: kept
    assert "2026-03-02" in trips()
    moved = tmp_path / "moved"
    moved.mkdir()
    for path in (sim_trip / "ground_truth").glob("*.parquet"):
        t = pq.read_table(path)
        radius = pa.compute.multiply(t.column("peduncle_radius_m"), 2.0)
        t = t.set_column(t.schema.get_field_index("peduncle_radius_m"), "peduncle_radius_m", radius)
        pq.write_table(t, moved / path.name)
    E.ingest_ground_truth(copy, moved, cfg)
    assert "2026-03-02" not in trips() and "2026-03-09" in trips()


def test_truth_attaches_to_frames_ingested_under_another_cultivar(sim_trip, tmp_path):
    """Sweep 5, K10: a recording ingested with ``--cultivar`` got none of its truth (the rows say
    the simulator's cultivar), and the message blamed another trip."""
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.storage import Storage

    storage = Storage(tmp_path / "s")
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions(cultivar="habanero"))
    assert E.ingest_ground_truth(storage, sim_trip / "ground_truth") == 3
    rows = storage.read("ground_truth", columns=["cultivar", "stamp_ns"]).to_pylist()
    assert {r["cultivar"] for r in rows} == {"habanero"} and len(rows) == 3
    # ingested again under its own cultivar (the frames move): the truth goes with them, none
    # left behind under habanero (the trip's truth, keyed by name and stamp, held each frame twice)
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions())
    assert E.ingest_ground_truth(storage, sim_trip / "ground_truth") == 3
    rows = storage.read("ground_truth", columns=["cultivar"]).to_pylist()
    assert [r["cultivar"] for r in rows] == ["ducati"] * 3


def test_truth_left_behind_in_another_trip_is_dropped(sim_trip, tmp_path):
    """A recording re-ingested into another trip: truth ingested again without a trip left the
    old trip's copy (the orphans were looked for in the last trip the loop had seen)."""
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.storage import Storage

    storage = Storage(tmp_path / "s")
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions(trip="first"))
    assert E.ingest_ground_truth(storage, sim_trip / "ground_truth") == 3
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions(trip="second"))
    assert {r["trip"] for r in storage.read("frames", columns=["trip"]).to_pylist()} == {"second"}
    assert E.ingest_ground_truth(storage, sim_trip / "ground_truth") == 3
    rows = storage.read("ground_truth", columns=["trip"]).to_pylist()
    assert [r["trip"] for r in rows] == ["second"] * 3


def test_images_of_one_name_in_two_cultivars_are_two_frames(tmp_path):
    """Sweep 6b, M9: frames were known by (recording, stamp) across cultivars: two teams'
    im0.png in one trip counted as one frame (the all-cultivars row said 3 frames of 6), and
    every bootstrap unit paired two frames (an interval of one point)."""
    from peduncle import build as B
    from peduncle import detect as D
    from peduncle.ingest.images import ingest_images
    from peduncle.storage import Storage
    from peduncle.train import train

    from .colour_images import write_labelled_images

    storage = Storage(tmp_path / "s")
    for cultivar, seed in (("aa", 0), ("bb", 1)):  # the same names, other pixels
        folder = write_labelled_images(tmp_path / cultivar, 3, seed=seed)
        ingest_images(folder, folder / "labels.csv", storage, cultivar=cultivar, trip="t")
    cfg = PipelineConfig.load(None, ["evaluation.split=all"])
    B.build(storage, cfg)
    ref = train("colour-only", storage, cfg).ref
    D.detect(storage, ref, cfg)
    rows = {r["cultivar"]: r for r in E.evaluate(storage, cfg)}
    assert rows["aa"]["frames"] == rows["bb"]["frames"] == 3
    assert rows["all"]["frames"] == 6  # before: 3


def test_truth_files_of_recordings_never_ingested_are_said_when_others_match(
    sim_trip, tmp_path, capsys
):
    """Sweep 10, R10: truth files of recordings that were never ingested were dropped unsaid
    whenever another file matched (only a folder matching nothing at all was warned of)."""
    import shutil

    import pyarrow.parquet as pq

    from peduncle.cli import main
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
    from peduncle.storage import Storage

    truth = shutil.copytree(sim_trip / "ground_truth", tmp_path / "truth")
    [mine] = truth.glob("*.parquet")
    t = pq.read_table(mine)
    stray = truth / "mercuno_giru_2026-03-02_r07.parquet"  # a recording not ingested
    names = ["mercuno_giru_2026-03-02_r07"] * t.num_rows
    pq.write_table(t.set_column(t.schema.get_field_index("recording"), "recording", [names]), stray)
    storage = Storage(tmp_path / "s")
    ingest_paths([sim_trip / "recordings"], storage, IngestOptions())
    said: list[str] = []
    assert E.ingest_ground_truth(storage, truth, on_warning=said.append) == 3
    assert len(said) == 1 and f"ground truth {truth}: 1 of 2 file(s) match no stored" in said[0]
    assert said[0].endswith(f"not used: {stray.name}") and mine.name not in said[0]
    said.clear()  # every file matching: nothing to say
    assert E.ingest_ground_truth(storage, sim_trip / "ground_truth", on_warning=said.append) == 3
    assert said == []
    main(["--json", "evaluate", "--ground-truth", str(truth), "--storage", storage.root])
    out = capsys.readouterr()
    assert stray.name in " ".join(out.err.split()), out.err


def test_truth_rows_with_nan_or_a_negative_radius_are_skipped_and_said(
    evaluated, sim_trip, tmp_path, capsys
):
    """Sweep 11, finding 3: a truth row with a NaN cut point made every cut-point error median
    NaN (`evaluate --json` then wrote NaN: not JSON), a negative radius was stored, both exit 0
    unsaid. Such rows are skipped, naming the file, recording, stamp and field."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from peduncle.cli import main
    from peduncle.cli.console import emit
    from peduncle.storage import Storage

    storage, cfg, _ = evaluated
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    bad = shutil.copytree(sim_trip / "ground_truth", tmp_path / "bad")
    [path] = bad.glob("*.parquet")
    rows = pq.read_table(path).to_pylist()
    assert len(rows) == 3
    rows[0]["cut_point"] = [float("nan")] * 3
    rows[1]["peduncle_radius_m"] = -0.01
    pq.write_table(pa.Table.from_pylist(rows, schema=pq.read_schema(path)), path)
    said: list[str] = []
    assert E.ingest_ground_truth(copy, bad, cfg, on_warning=said.append) == 1
    [text] = said
    assert f"ground truth {bad}: 2 frame(s) skipped" in text and str(path) in text
    for r, field in ((rows[0], "cut_point"), (rows[1], "peduncle_radius_m")):
        assert f"{r['recording']} stamp {r['stamp_ns']}: {field}" in text
    stored = [
        t for t in copy.read("ground_truth").to_pylist() if t["recording"] == rows[0]["recording"]
    ]
    # the skipped frames' earlier truth went too: what is stored is only what was given
    assert [t["stamp_ns"] for t in stored] == [rows[2]["stamp_ns"]]
    code = main(["--set", "evaluation.split=all", "--json", "evaluate", "--storage", copy.root])
    out = capsys.readouterr()
    json.loads(out.out, parse_constant=lambda c: pytest.fail(f"--json wrote {c}"))
    assert code in (0, 1), out.err
    # what else could be NaN is null under --json, and left out of the quantiles
    assert E._quantiles([1.0, float("nan"), 3.0]) == (2.0, 2.8)
    emit(SimpleNamespace(json=True), {"median": float("nan"), "rows": [{"p90": float("inf")}]})
    assert json.loads(capsys.readouterr().out) == {"median": None, "rows": [{"p90": None}]}
