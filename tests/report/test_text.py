"""Words for people (`peduncle.report.text`): number formats and the summary's sentences."""

from __future__ import annotations

import math

from peduncle.report.text import best_model, num, pct, summary_sentences, thousands

from .factory import PREVIOUS, TRIP, metrics_row


def test_number_formats():
    assert num(None) == num(math.nan) == num(math.inf) == "–"
    assert num(1234) == "1,234" and num(0.5) == "0.500" and num(0.25, 1) == "0.2"
    assert pct(None) == "–" and pct(0.456) == "46%"
    assert thousands(None) == "–" and thousands(12345.4) == "12,345"


def _model(name: str, **values) -> dict:
    return {**metrics_row(name, "ducati"), "model": name, **values}


def test_best_model_is_chosen_on_validation_not_on_the_reported_figures():
    # a: the best test figures, no validation figures; b and c: level after the filter
    a = _model("pfh-svm-all", pose_cut_success_rate=0.9, filtered_best_f1=0.9)
    b = _model("miniinception-all-41f", validation_filtered_f1=0.6, validation_f1=0.3)
    c = _model("miniinception-all-74f", validation_filtered_f1=0.6, validation_f1=0.4)
    b.update(pose_cut_success_rate=0.0, filtered_best_f1=0.1)
    assert best_model([a, b, c]) is c
    assert best_model([a, b]) is b
    assert best_model([a]) is a
    # on the all-cultivars page, a model of every cultivar before a cultivar's (sweep 24, F3:
    # pfh-svm-ducati, "ducati" after "all" by name, was the index's best for all cultivars)
    one = {**_model("pfh-svm-all", validation_filtered_f1=0.9), "model": "pfh-svm-ducati"}
    one, every = {**one, "cultivar": "all"}, {**_model("pfh-svm-all"), "cultivar": "all"}
    assert best_model([one, every]) is every and best_model([one]) is one
    assert best_model([{**one, "cultivar": "ducati"}, {**every, "cultivar": "ducati"}])[
        "model"
    ] == ("pfh-svm-ducati")


def test_summary_without_truth_or_previous_trip():
    m = _model("pfh-svm-all", truth_targets=0, pose_cut_success_rate=None)
    summary, changes = summary_sentences("ducati", TRIP, "test", [m], None, [])
    assert "cultivar ducati on trip 2026-03-02" in summary[0]
    assert any("could not be estimated" in s for s in summary)
    assert changes == [
        "This is the first trip with results in this storage: nothing to compare with."
    ]
    _, changes = summary_sentences("all", TRIP, "test", [m], PREVIOUS, [])
    assert changes == ["The previous trip (2026-02-01) has no results for all cultivars together."]


def test_cut_figures_over_some_frames_only_say_so():
    """Sweep 22, D1: frames scored without ground truth leave the cut figures unsaid."""
    m = _model("pfh-svm-all", frames=9, frames_without_truth=3)
    summary, _ = summary_sentences("ducati", TRIP, "test", [m], None, [])
    assert any(s.startswith("3 of the frames scored have no such ground truth") for s in summary)
    for lacking in (0, None):  # none, or a row scored before they were counted
        summary, _ = summary_sentences(
            "ducati", TRIP, "test", [{**m, "frames_without_truth": lacking}], None, []
        )
        assert not any("have no such ground truth" in s for s in summary)


def test_a_model_of_some_cultivars_is_said_on_the_all_cultivars_page():
    """Sweep 4, H2: a model trained on ducati alone had an "all" row of ducati's frames only,
    headlined on the all-cultivars page as the trip's result without a word."""
    from peduncle.report.text import partial_models

    rows = [{"model": "pfh-svm-all", "cultivar": c} for c in ("all", "ducati", "mercuno")] + [
        {"model": "pfh-svm-ducati", "cultivar": c} for c in ("all", "ducati")
    ]
    models = [{"model": "pfh-svm-all"}, {"model": "pfh-svm-ducati"}]
    [said] = partial_models(models, rows, ["ducati", "mercuno"])
    assert said.startswith("pfh-svm-ducati has results for ducati only, not mercuno")
    assert partial_models(models, rows, ["ducati"]) == []


def test_detections_of_two_versions_on_a_page_are_said():
    # sweep 9: after `run reprocess-cultivar --cultivar mercuno` with a newer pfh-svm-all, the
    # all-cultivars page named one version over figures pooling both, without a word
    from peduncle.report.text import mixed_versions

    dets = [
        {"model": "pfh-svm-all", "model_version": "v1", "cultivar": "ducati"},
        {"model": "pfh-svm-all", "model_version": "v2", "cultivar": "mercuno"},
        {"model": "colour-only-all", "model_version": "v9", "cultivar": "ducati"},
        {"model": "colour-only-all", "model_version": "v9", "cultivar": "mercuno"},
    ]
    (said,) = mixed_versions(dets, "2026-03-09")
    assert "pfh-svm-all's figures on this page pool the detections of 2 versions" in said
    assert "(v1: ducati; v2: mercuno)" in said and "--trip 2026-03-09" in said
    assert mixed_versions(dets[2:], "2026-03-09") == []
    # what summary.json's `mixed_versions` of a model holds (sweep 10, R5)
    from peduncle.report.text import detection_versions

    assert detection_versions(dets) == {
        "colour-only-all": {"v9": ["ducati", "mercuno"]},
        "pfh-svm-all": {"v1": ["ducati"], "v2": ["mercuno"]},
    }


def test_frames_without_labels_are_said_not_to_be_covered_by_f1():
    """Sweep 16, M1: "6 camera close-ups" counted frames without labels, which no F1 covers,
    unsaid."""
    from peduncle.report.tables import depth_coverage

    def det(stamp: int, labelled: bool, model: str = "pfh-svm-all") -> dict:
        tp = [1] if labelled else None
        frame = {"cultivar": "ducati", "recording": "r", "stamp_ns": stamp, "pepper_index": 0}
        return frame | {"model": model, "is_target": True, "n_points": 10, "raw_tp": tp}

    # frame 3: labelled, its RoI's counts of one model only (the other's gone: still labelled)
    dets = [det(1, True), det(2, False), det(2, False, "other"), det(3, False), det(3, True)]
    coverage = depth_coverage(dets, [])
    assert coverage["unlabelled_frames"] == 1
    m = _model("pfh-svm-all", frames=6)
    summary, _ = summary_sentences("ducati", TRIP, "test", [m], None, [], coverage)
    assert "1 of these close-ups carry no peduncle labels, so no F1 figure covers them." in summary
    summary, _ = summary_sentences("ducati", TRIP, "test", [m], None, [], depth_coverage([], [m]))
    assert not any("no peduncle labels" in s for s in summary)


def test_a_cultivar_model_scored_on_another_cultivar_is_said():
    """Sweep 23, E5: `detect --model colour-only-ducati --cultivar mercuno` put the ducati
    model's figures on mercuno's page, and mixed both in its all row, unsaid."""
    from peduncle.report.text import other_cultivar_models

    rows = [{"model": "colour-only-ducati", "cultivar": c} for c in ("all", "ducati", "mercuno")]
    rows += [{"model": "colour-only-all", "cultivar": c} for c in ("all", "ducati", "mercuno")]
    for page in ("mercuno", "all"):
        models = [r for r in rows if r["cultivar"] == page]
        [said] = other_cultivar_models(models, rows)
        assert said.startswith(
            "colour-only-ducati was trained on ducati only: its figures on mercuno"
        )
    assert other_cultivar_models([r for r in rows if r["cultivar"] == "ducati"], rows) == []
    own = [r for r in rows if r["cultivar"] != "mercuno"]  # scored on ducati alone
    assert other_cultivar_models([r for r in own if r["cultivar"] == "all"], own) == []
