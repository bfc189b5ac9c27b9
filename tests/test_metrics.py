import numpy as np
import pytest

from peduncle.metrics import (
    Counts,
    CutRule,
    CutTruth,
    at_threshold,
    axis_angle_deg,
    counts,
    cut_succeeds,
    point_to_polyline,
    pr_curve,
    segment_distance,
)
from peduncle.pose import tool_frame


def test_counts_ignore_unlabelled():
    labels = np.array([1, 1, 2, 2, 0, 0])
    pred = np.array([1, 0, 1, 0, 1, 0], bool)
    c = counts(pred, labels)
    assert c == Counts(tp=1, fp=1, fn=1)
    assert c.precision == 0.5 and c.recall == 0.5 and c.f1 == 0.5


def test_degenerate_cases():
    assert Counts(0, 0, 0).f1 == 0.0
    all_unlabelled = counts(np.ones(4, bool), np.zeros(4))
    assert all_unlabelled == Counts(0, 0, 0)
    all_negative = counts(np.ones(3, bool), np.full(3, 2))
    assert all_negative.precision == 0.0 and all_negative.fp == 3
    assert Counts(1, 2, 3) + Counts(1, 1, 1) == Counts(2, 3, 4)


# ---- curves


def _grid_counts(scores, labels, grid):
    c = [counts(scores >= t, labels) for t in grid]
    return [np.array([getattr(x, f) for x in c]) for f in ("tp", "fp", "fn")]


def test_pr_curve_by_hand():
    # scores of 4 labelled points (1 = peduncle, 2 = not) and 1 unlabelled
    scores = np.array([0.9, 0.6, 0.4, 0.2, 0.95])
    labels = np.array([1, 2, 1, 2, 0])
    grid = np.array([0.1, 0.5, 0.8])
    c = pr_curve(grid, *_grid_counts(scores, labels, grid))
    # t=0.1: all four predicted: tp 2 fp 2 -> P .5 R 1; t=0.5: 0.9, 0.6 -> tp 1 fp 1 -> P .5 R .5
    # t=0.8: 0.9 -> P 1 R .5
    np.testing.assert_allclose(c.precision, [0.5, 0.5, 1.0])
    np.testing.assert_allclose(c.recall, [1.0, 0.5, 0.5])
    np.testing.assert_allclose(c.f1, [2 / 3, 0.5, 2 / 3])
    assert c.best_f1 == pytest.approx(2 / 3) and c.best_threshold == 0.1  # lowest of the ties
    # AP from the top: R 0 -> .5 at P 1 (t=.8), .5 -> .5 (t=.5), .5 -> 1 at P .5 (t=.1)
    assert c.average_precision == pytest.approx(0.5 * 1.0 + 0.0 + 0.5 * 0.5)
    assert c.positives == 2
    assert at_threshold(c, 0.52)[2] == pytest.approx(0.5)


def test_pr_curve_matches_sklearn_when_the_grid_holds_every_score():
    from sklearn.metrics import average_precision_score

    rng = np.random.default_rng(0)
    scores = rng.random(200).round(2)
    labels = np.where(rng.random(200) < 0.3 + 0.5 * scores, 1, 2)
    grid = np.unique(scores)
    c = pr_curve(grid, *_grid_counts(scores, labels, grid))
    assert c.average_precision == pytest.approx(average_precision_score(labels == 1, scores))


def test_pr_curve_all_negative_and_all_unlabelled():
    grid = np.linspace(0, 1, 5)
    neg = pr_curve(grid, *_grid_counts(np.array([0.3, 0.7]), np.array([2, 2]), grid))
    assert neg.best_f1 == 0.0 and neg.average_precision == 0.0 and neg.positives == 0
    assert (neg.recall == 0).all()
    none = pr_curve(grid, *_grid_counts(np.array([0.3, 0.7]), np.array([0, 0]), grid))
    assert none.best_f1 == 0.0 and (none.precision == 1.0).all() and none.positives == 0


# ---- poses


def test_point_to_polyline_and_axis_angle():
    line = np.array([[0, 0, 0], [0, 0.01, 0], [0, 0.03, 0]], float)
    d, along = point_to_polyline(np.array([0.004, 0.02, 0.0]), line)
    assert d == pytest.approx(0.004) and along == pytest.approx(2 / 3)
    d, along = point_to_polyline(np.array([0, -0.01, 0.0]), line)
    assert d == pytest.approx(0.01) and along == 0.0
    assert axis_angle_deg([0, 1, 0], [0, -1, 0]) == pytest.approx(0.0)  # a line has no sign
    assert axis_angle_deg([0, 1, 0], [1, 1, 0]) == pytest.approx(45.0)


def test_segment_distance_cases():
    o = np.zeros(3)
    assert segment_distance(
        o, np.array([1.0, 0, 0]), np.array([0.5, 1, 0]), np.array([0.5, 2, 0])
    ) == pytest.approx(1.0)
    # crossing segments (skew, 0.2 apart)
    assert segment_distance(
        np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0, -1, 0.2]), np.array([0, 1, 0.2])
    ) == pytest.approx(0.2)
    # parallel
    assert segment_distance(
        o, np.array([1.0, 0, 0]), np.array([0, 0.3, 0]), np.array([1.0, 0.3, 0])
    ) == pytest.approx(0.3)


def _straight_truth():
    # fruit below, peduncle straight up the y axis from y=0 to y=0.05, radius 4 mm
    line = np.stack([np.zeros(11), np.linspace(0, 0.05, 11), np.zeros(11)], 1)
    return CutTruth(line, 0.004, np.array([0.0, -0.04, 0.0]), 0.04)


RULE = CutRule(
    blade_width=0.02, travel=0.01, end_margin=0.05, min_angle_deg=45.0, behind_tolerance=0.5
)


def _blade_at(angle_deg: float):
    """A tool rotation whose blade lies in the x-y plane at `angle_deg` to the peduncle (y)."""
    a = np.radians(angle_deg)
    axis = np.array([-np.cos(a), np.sin(a), 0.0])  # the tool's x: across the blade (y)
    return tool_frame(np.array([0, 0.025, 0.5]), axis).rotation


def test_cut_success_geometry():
    truth = _straight_truth()
    rot = tool_frame(np.array([0, 0.025, 0.5]), np.array([0, 1.0, 0])).rotation
    # rotation built for a camera at the origin looking down +z: blade along x, across the axis,
    # pushed along +z (away from the camera)
    good = np.array([0.0, 0.025, 0.0])
    assert cut_succeeds(good, rot, truth, RULE)  # crossing cleanly, square to the peduncle
    assert cut_succeeds(good + [0.005, 0, 0], rot, truth, RULE)  # off centre, peduncle in span
    assert not cut_succeeds(good + [0.008, 0, 0], rot, truth, RULE)  # peduncle past the blade end
    assert not cut_succeeds(good + [0.02, 0, 0], rot, truth, RULE)  # misses sideways
    # the pose on the peduncle's front surface (as seen points are): pushed through, it cuts
    assert cut_succeeds(good - [0, 0, 0.004], rot, truth, RULE)
    assert not cut_succeeds(good - [0, 0, 0.015], rot, truth, RULE)  # stops short of it
    assert not cut_succeeds(good + [0, 0, 0.01], rot, truth, RULE)  # starts behind it
    assert not cut_succeeds(np.array([0, 0.001, 0.0]), rot, truth, RULE)  # at the fruit
    assert not cut_succeeds(np.array([0, 0.06, 0.0]), rot, truth, RULE)  # past the branch


def test_a_blade_along_the_peduncle_or_grazing_it_cuts_nothing():
    truth = _straight_truth()
    good = np.array([0.0, 0.025, 0.0])
    # along the peduncle, right on its centreline
    along = tool_frame(np.array([0, 0.025, 0.5]), np.array([1.0, 0, 0])).rotation
    assert not cut_succeeds(good, along, truth, RULE)
    # a 60-degree axis error (30 degrees between blade and peduncle) fails; 30 degrees passes
    assert not cut_succeeds(good, _blade_at(30.0), truth, RULE)
    assert cut_succeeds(good, _blade_at(60.0), truth, RULE)
    assert cut_succeeds(good, _blade_at(90.0), truth, RULE)
    # grazing: starting 3.9 mm past the centreline of a peduncle of radius 4 mm, the blade
    # only touches its back; within half a radius it still cuts
    rot = _blade_at(90.0)
    assert not cut_succeeds(good + [0, 0, 0.0039], rot, truth, RULE)
    assert cut_succeeds(good + [0, 0, 0.0019], rot, truth, RULE)
    # grazing sideways: the peduncle at the blade's very end
    assert not cut_succeeds(good + [0.0099, 0, 0], rot, truth, RULE)
    # the blade entering the fruit fails even when it crosses the peduncle
    fruit_near = truth._replace(fruit_centre=np.array([0.0, 0.012, 0.0]), fruit_radius=0.015)
    assert not cut_succeeds(good, rot, fruit_near, RULE)


def test_average_precision_when_recall_falls_after_filtering():
    # recall (high threshold first): 0.5, 0 (the cluster switched), 1.0; precision 1, 1, 0.5
    grid = np.array([0.2, 0.5, 0.8])
    tp, fp, fn = np.array([2, 0, 1]), np.array([2, 0, 0]), np.array([0, 2, 1])
    c = pr_curve(grid, tp, fp, fn)
    np.testing.assert_allclose(c.recall, [1.0, 0.0, 0.5])
    # recall reached so far: 0.5, 0.5, 1.0 -> AP = 0.5 * 1 + 0 + 0.5 * 0.5
    assert c.average_precision == pytest.approx(0.75)
