"""Evaluation metrics: point-wise (pixel-wise) detection counts, precision, recall, F1."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

POSITIVE, NEGATIVE, UNLABELLED = 1, 2, 0  # annotation mask values


class Counts(NamedTuple):
    tp: int
    fp: int
    fn: int

    def __add__(self, other: Counts) -> Counts:  # type: ignore[override]
        return Counts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else 0.0

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else 0.0

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else 0.0


def counts(predicted: np.ndarray, labels: np.ndarray) -> Counts:
    """Counts of a boolean prediction against 0/1/2 labels; unlabelled (0) is ignored."""
    predicted = np.asarray(predicted, dtype=bool)
    labels = np.asarray(labels)
    pos, neg = labels == POSITIVE, labels == NEGATIVE
    return Counts(
        int(np.sum(predicted & pos)), int(np.sum(predicted & neg)), int(np.sum(~predicted & pos))
    )


# ------------------------------------------------------------------------------------ curves


class Curve(NamedTuple):
    """A precision-recall curve over a threshold grid (ascending thresholds)."""

    grid: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    f1: np.ndarray
    best_f1: float
    best_threshold: float
    average_precision: float
    positives: int


def pr_curve(grid: np.ndarray, tp: np.ndarray, fp: np.ndarray, fn: np.ndarray) -> Curve:
    """Precision, recall, F1 per grid threshold from summed counts (precision of an empty
    prediction is 1, sklearn's convention), the best F1 and its threshold (the lowest of ties),
    and average precision as the step sum over the grid from the highest threshold down,
    AP = sum_k (R_k - R_{k-1}) P_k with R = 0 above the grid (sklearn's definition, evaluated at
    the grid's thresholds instead of at every distinct score; R_k is the best recall reached at
    thresholds >= the k-th, which is recall itself when it only grows, as raw curves do)."""
    grid = np.asarray(grid, np.float64)
    tp, fp, fn = (np.asarray(a, np.float64) for a in (tp, fp, fn))
    predicted, positives = tp + fp, tp + fn
    precision = np.divide(tp, predicted, out=np.ones_like(tp), where=predicted > 0)
    recall = np.divide(tp, positives, out=np.zeros_like(tp), where=positives > 0)
    denom = 2 * tp + fp + fn
    f1 = np.divide(2 * tp, denom, out=np.zeros_like(tp), where=denom > 0)
    best = int(np.argmax(f1)) if len(f1) else 0
    order = np.argsort(-grid, kind="stable")  # high threshold (low recall) first
    # after the filter recall need not grow as the threshold falls (the largest cluster can
    # switch): count only recall not reached at a higher threshold, so AP stays in [0, 1]
    r_desc = np.maximum.accumulate(recall[order]) if len(grid) else recall
    p_desc = precision[order]
    ap = float(np.sum(np.diff(np.concatenate([[0.0], r_desc])) * p_desc)) if len(grid) else 0.0
    n_pos = int(positives.max()) if len(positives) else 0
    return Curve(
        grid,
        precision,
        recall,
        f1,
        float(f1[best]) if len(f1) else 0.0,
        float(grid[best]) if len(grid) else 0.0,
        ap if n_pos else 0.0,
        n_pos,
    )


def grid_index(grid: np.ndarray, threshold: float) -> int:
    """The index of the grid threshold nearest `threshold`."""
    return int(np.argmin(np.abs(np.asarray(grid, np.float64) - threshold)))


def at_threshold(curve: Curve, threshold: float) -> tuple[float, float, float]:
    """(precision, recall, F1) at the grid threshold nearest `threshold`."""
    i = grid_index(curve.grid, threshold)
    return float(curve.precision[i]), float(curve.recall[i]), float(curve.f1[i])


# ------------------------------------------------------------------------------------ poses


def point_to_polyline(point: np.ndarray, polyline: np.ndarray) -> tuple[float, float]:
    """Distance from a point to a polyline (n, 3), and where the nearest point lies along it as
    a fraction of its length (0 at the first vertex, 1 at the last)."""
    p = np.asarray(point, np.float64)
    a, b = np.asarray(polyline[:-1], np.float64), np.asarray(polyline[1:], np.float64)
    ab = b - a
    seg_len2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(seg_len2, 1e-18), 0.0, 1.0)
    nearest = a + t[:, None] * ab
    d = np.linalg.norm(nearest - p, axis=1)
    i = int(np.argmin(d))
    seg = np.sqrt(seg_len2)
    total = float(seg.sum())
    along = (float(seg[:i].sum()) + t[i] * seg[i]) / total if total > 0 else 0.0
    return float(d[i]), along


def axis_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two axes as lines (0..90 degrees: the sign of a direction is ignored)."""
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), 0.0, 1.0))))


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 (3D), by the clamped closed form
    (Lumelsky's method: clamp s, solve t, re-clamp s)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    if a <= 1e-18 and e <= 1e-18:
        return float(np.linalg.norm(r))
    if a <= 1e-18:
        s, t = 0.0, float(np.clip(f / e, 0, 1))
    else:
        c = float(d1 @ r)
        if e <= 1e-18:
            s, t = float(np.clip(-c / a, 0, 1)), 0.0
        else:
            b = float(d1 @ d2)
            den = a * e - b * b
            s = float(np.clip((b * f - c * e) / den, 0, 1)) if den > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0:
                s, t = float(np.clip(-c / a, 0, 1)), 0.0
            elif t > 1:
                s, t = float(np.clip((b - c) / a, 0, 1)), 1.0
    return float(np.linalg.norm(p0 + s * d1 - (q0 + t * d2)))


def segment_to_point(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> float:
    return segment_distance(p0, p1, np.asarray(c, np.float64), np.asarray(c, np.float64))


class CutTruth(NamedTuple):
    """The simulator's truth for one target fruit (camera frame, metres)."""

    centreline: np.ndarray  # (n, 3) from the fruit top to the branch
    radius: float
    fruit_centre: np.ndarray
    fruit_radius: float


class CutRule(NamedTuple):
    """What counts as a cut (`EvaluationConfig`'s values)."""

    blade_width: float  # m: the blade is a segment this long, centred at the pose
    travel: float  # m: how far the blade is pushed along the approach direction through the cut
    end_margin: float  # fraction of the peduncle's length kept clear at either end
    min_angle_deg: float  # between the peduncle and the plane the blade sweeps
    behind_tolerance: float  # peduncle radii the blade may start past the centreline


def blade(
    position: np.ndarray, rotation: np.ndarray, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """The blade segment of a tool pose: `width` long along the tool's y axis (across the
    peduncle axis x and the approach z), centred at the position."""
    y = np.asarray(rotation, np.float64)[:, 1]
    p = np.asarray(position, np.float64)
    return p - 0.5 * width * y, p + 0.5 * width * y


def cut_succeeds(
    position: np.ndarray, rotation: np.ndarray, truth: CutTruth, rule: CutRule
) -> bool:
    """A blade at this pose, pushed along the approach direction (the tool's z) through the cut,
    severs the true peduncle: the centreline crosses the rectangle the blade sweeps (the tool's
    y-z plane; from `behind_tolerance` radii behind the pose to `travel` ahead of it) with the
    whole peduncle inside the blade's span (a radius clear of either end), at an angle of at
    least `min_angle_deg` to that plane, away from both ends of the peduncle (`end_margin` of its
    length: the fruit end and the branch end), and the blade, up to the crossing, stays out of
    the fruit (a sphere through its top)."""
    rot = np.asarray(rotation, np.float64)
    x, y, z = rot[:, 0], rot[:, 1], rot[:, 2]
    p = np.asarray(position, np.float64)
    line = np.asarray(truth.centreline, np.float64)
    side = (line - p) @ x  # signed distance of each vertex from the swept plane
    lengths = np.linalg.norm(np.diff(line, axis=0), axis=1)
    half_span = 0.5 * rule.blade_width - truth.radius
    for i in range(len(line) - 1):
        a, b = side[i], side[i + 1]
        if a * b > 0 or a == b:  # this piece does not cross the plane (or lies in it)
            continue
        t = a / (a - b)
        c = line[i] + t * (line[i + 1] - line[i]) - p
        depth = float(c @ z)
        along = (lengths[:i].sum() + t * lengths[i]) / max(lengths.sum(), 1e-18)
        if (
            abs(c @ y) <= half_span
            and -rule.behind_tolerance * truth.radius <= depth <= rule.travel
            and 90.0 - axis_angle_deg(line[i + 1] - line[i], x) >= rule.min_angle_deg
            and rule.end_margin <= along <= 1.0 - rule.end_margin
            and _clear_of_fruit(p, rot, truth, rule.blade_width, depth)
        ):
            return True
    return False


def _clear_of_fruit(
    position: np.ndarray, rotation: np.ndarray, truth: CutTruth, width: float, depth: float
) -> bool:
    """The blade stays out of the fruit while it is pushed from the pose to `depth`."""
    z = rotation[:, 2]
    b0, b1 = blade(position, rotation, width)
    return all(
        segment_to_point(b0 + s * z, b1 + s * z, truth.fruit_centre) > truth.fruit_radius
        for s in np.linspace(min(0.0, depth), max(0.0, depth), 5)
    )


def pr_summary(scores: np.ndarray, labels: np.ndarray) -> dict:
    """Pixel/point PR over the score threshold on labelled items (labels 1 positive, 2 negative,
    0 ignored): best F1 with its threshold, precision and recall, and average precision."""
    scores = np.asarray(scores, np.float64).ravel()
    labels = np.asarray(labels).ravel()
    keep = (labels == POSITIVE) | (labels == NEGATIVE)
    s, y = scores[keep], labels[keep] == POSITIVE
    n_pos = int(y.sum())
    out = {"positives": n_pos, "negatives": int((~y).sum())}
    if n_pos == 0 or len(y) == 0:
        return {**out, "f1": 0.0, "precision": 0.0, "recall": 0.0, "threshold": None, "ap": 0.0}
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]  # last index of each distinct score
    tp = np.cumsum(y)[last]
    fp = (last + 1) - tp
    precision = tp / (tp + fp)
    recall = tp / n_pos
    f1 = np.where(tp > 0, 2 * precision * recall / np.maximum(precision + recall, 1e-300), 0)
    best = int(np.argmax(f1))
    ap = float(np.sum(np.diff(np.r_[0.0, recall]) * precision))
    return {
        **out,
        "f1": float(f1[best]),
        "precision": float(precision[best]),
        "recall": float(recall[best]),
        "threshold": float(s[last[best]]),
        "ap": ap,
    }


# ------------------------------------------------------------------------------ intervals


def f1_of_counts(c: np.ndarray) -> np.ndarray:
    """F1 of (..., 3) summed (tp, fp, fn) counts (0 where nothing is positive or predicted)."""
    c = np.asarray(c, np.float64)
    tp, denom = c[..., 0], 2 * c[..., 0] + c[..., 1] + c[..., 2]
    return np.divide(2 * tp, denom, out=np.zeros_like(tp), where=denom > 0)


def bootstrap_samples(n_units: int, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, n_units) indices: each row a resample, with replacement, of the units (frames)."""
    return np.random.default_rng(seed).integers(0, n_units, (n_boot, n_units))


def ci95(samples: np.ndarray) -> tuple[float, float]:
    """The percentile 95% interval of bootstrap samples."""
    lo, hi = np.percentile(np.asarray(samples, np.float64), [2.5, 97.5])
    return float(lo), float(hi)
