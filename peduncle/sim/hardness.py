"""How hard the synthetic scenes are: F1 of single-cue rules inside the study's RoI.

If one cue alone (colour, local geometry, position above the fruit, depth edges, or the method's
3D filter on its own) scores well, the scenes are too easy and any comparison of detectors on
them means little. Two rules are fixed ("every green pixel", "every RoI pixel"); the others are
*fitted* (a colour model, an SVM, a threshold, a cylinder's size) on recordings simulated with
another seed (`HardnessConfig.fit_seed_offset`) than the ones they are scored on, so a rule
cannot learn the scored frames. Every rule is counted with the pooled `Counts` of the RoI's
labelled pixels, unlabelled ignored; a rule on points predicts on the pixels with depth, so a
peduncle pixel without depth is its miss (as the study counts a point detector).

A rule is a pair of plain functions in `RULES`: `fit(samples, cfg, hcfg)` on the fit frames'
`RoiSample`s gives a small fitted dataclass (or None), `predict(fitted, sample, cfg)` a boolean
mask over the sample's pixels or points.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field, replace

import cv2
import numpy as np

from ..config import PipelineConfig
from ..features import roi_features
from ..filtering import filter_curve, filter_peduncle
from ..geometry import Box3D, Intrinsics, backproject, fruit_top, peduncle_box, up_direction
from ..metrics import NEGATIVE, POSITIVE, Counts, counts, pr_curve
from ..models.svm import SvmModel, fit_svm
from ..pepper import PepperModel, rgb_to_hsv
from ..roi import Box, roi_from_pepper_box
from .appearance import Appearance
from .generate import SimFrame, simulate_recording
from .meshes import FRUIT
from .structure import Structure, parse_structure

# "Green": hue 60-170 degrees with some saturation and light; a generous plant-green rule.
GREEN_HUE_DEG = (60.0, 170.0)
GREEN_MIN_SATURATION = 0.15
GREEN_MIN_VALUE = 0.08


@dataclass(frozen=True)
class HardnessConfig:
    """What the fitted rules may tune, and how they are fitted."""

    # the fit recordings' seed is the scored seed plus this (never 0: fitting on the scored
    # frames would let a rule learn them)
    fit_seed_offset: int = 1
    seed: int = 0  # of the pixel samples and the SVM's fit
    threshold_grid_size: int = 128  # candidate thresholds: quantiles of the fit scores
    pepper_pixels_per_frame: int = 20_000  # full-frame sample that fits the pepper verdict
    # local depth range (max - min of the valid depths in a window, over the pixel's depth)
    edge_windows_px: tuple[int, ...] = (3, 5, 9)
    # the cylinder around the up axis through the estimated fruit top: radius, where its bottom
    # lies along up from the top, and its height
    cylinder_radii_m: tuple[float, ...] = (0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05, 0.06)
    cylinder_bottoms_m: tuple[float, ...] = (-0.02, -0.01, 0.0, 0.01, 0.02)
    cylinder_heights_m: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.1)

    def __post_init__(self) -> None:
        if self.fit_seed_offset == 0:
            raise ValueError("hardness.fit_seed_offset must not be 0 (fit on the scored frames)")
        if self.threshold_grid_size < 2:
            raise ValueError("hardness.threshold_grid_size must be >= 2")
        if self.pepper_pixels_per_frame < 1:
            raise ValueError("hardness.pepper_pixels_per_frame must be >= 1")
        if not self.edge_windows_px or min(self.edge_windows_px) < 3:
            raise ValueError("hardness.edge_windows_px: windows of at least 3 px")
        for f in ("cylinder_radii_m", "cylinder_heights_m"):
            if not getattr(self, f) or min(getattr(self, f)) <= 0:
                raise ValueError(f"hardness.{f}: positive values")
        if not self.cylinder_bottoms_m:
            raise ValueError("hardness.cylinder_bottoms_m must not be empty")


def green_pixels(rgb: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hue = hsv[..., 0] * (360.0 / 256.0)
    return (
        (hue >= GREEN_HUE_DEG[0])
        & (hue <= GREEN_HUE_DEG[1])
        & (hsv[..., 1] >= GREEN_MIN_SATURATION * 255)
        & (hsv[..., 2] >= GREEN_MIN_VALUE * 255)
    )


# ------------------------------------------------------------------------------ one RoI's data


@dataclass
class Cues:
    """What the fitted models say about one sample (None where a model could not be fitted)."""

    colour: np.ndarray | None  # (h, w) peduncle log-odds of each RoI pixel
    is_pepper: np.ndarray  # (n,) the pepper verdict at each point (filter step 3)
    svm: np.ndarray | None  # (n,) FPFH-only SVM decision value at each point


@dataclass
class RoiSample:
    """The target RoI of one simulated frame: its pixels, its points and its 3D peduncle box."""

    source: tuple  # (seed, cultivar, site, recording, frame index)
    colour: np.ndarray  # (h, w, 3) RGB crop
    labels: np.ndarray  # (h, w) 0 unlabelled / 1 peduncle / 2 negative
    edges: dict[int, np.ndarray]  # window px -> (h, w) relative local depth range, NaN: no depth
    xyz: np.ndarray  # (n, 3) camera frame, the crop's valid-depth pixels in row-major order
    pix: np.ndarray  # (n, 2) their (row, col) in the crop
    fpfh: np.ndarray | None  # (n, 33)
    box: Box3D | None  # the study's 3D peduncle box above the visible target fruit
    cues: Cues | None = None

    @property
    def point_labels(self) -> np.ndarray:
        return self.labels[self.pix[:, 0], self.pix[:, 1]]

    @property
    def depthless_positives(self) -> int:
        """Labelled peduncle pixels without a point: misses of every point rule."""
        return int((self.labels == POSITIVE).sum()) - int((self.point_labels == POSITIVE).sum())

    def to_pixels(self, point_mask: np.ndarray) -> np.ndarray:
        """A point prediction on the crop's pixels (a pixel without depth is never predicted)."""
        out = np.zeros(self.labels.shape, bool)
        out[self.pix[:, 0], self.pix[:, 1]] = point_mask
        return out

    @property
    def point_colour(self) -> np.ndarray | None:
        c = self.cues.colour if self.cues is not None else None
        return None if c is None else c[self.pix[:, 0], self.pix[:, 1]]


def depth_edges(depth_m: np.ndarray, windows: Iterable[int]) -> dict[int, np.ndarray]:
    """Per window: (max - min) of the valid depths around each pixel, over its own depth.

    A range rather than a derivative so that a pixel beside a depth hole (the sensor drops depth
    at edges) still compares with the valid neighbours it has.
    """
    z = np.asarray(depth_m, np.float32)
    valid = np.isfinite(z) & (z > 0)
    lo_in, hi_in = np.where(valid, z, np.float32(1e9)), np.where(valid, z, np.float32(0))
    out = {}
    for w in windows:
        k = np.ones((w, w), np.uint8)
        rng = cv2.dilate(hi_in, k) - cv2.erode(lo_in, k)
        out[w] = np.where(valid, rng / np.where(valid, z, 1), np.nan).astype(np.float32)
    return out


def roi_sample(
    frame: SimFrame,
    cfg: PipelineConfig,
    hcfg: HardnessConfig,
    source: tuple = (),
    fruit: tuple[Box, int] | None = None,
) -> RoiSample | None:
    """The frame's target RoI as the pipeline's build sees it (None: the RoI is empty), or the
    RoI of another visible `fruit` (its box and instance id).

    The 3D box comes from the visible fruit's points (the ground-truth mask where the pipeline
    has the pepper detector's), with build's depth-spread clean-up.
    """
    h, w = frame.annotation.shape
    box, instance = fruit or (frame.target_box, frame.scene.target_fruit)
    roi = roi_from_pepper_box(box, w, h, cfg.roi)
    if roi.empty:
        return None
    sl = roi.slices()
    c = frame.scene.camera.intrinsics
    k = Intrinsics(c.fx, c.fy, c.cx, c.cy)
    depth_m = frame.rendered.depth_mm.astype(np.float32) / 1000.0
    xyz, pix = backproject(depth_m[sl], Intrinsics(k.fx, k.fy, k.cx - roi.x0, k.cy - roi.y0))
    up = up_direction(frame.scene.camera.rotation)
    support, _ = backproject(depth_m, k, frame.rendered.instances == instance)
    box = None
    if len(support):
        near = np.abs(support[:, 2] - np.median(support[:, 2])) <= cfg.pepper.max_depth_spread_m
        support = support[near]
        if len(support) >= cfg.pepper.min_points:
            box = peduncle_box(support, up, cfg.peduncle_box)
    edges = {win: e[sl] for win, e in depth_edges(depth_m, hcfg.edge_windows_px).items()}
    fpfh = roi_features(depth_m, roi, k, cfg.features)[1]
    return RoiSample(
        source,
        frame.rendered.colour[sl].copy(),
        frame.annotation[sl].copy(),
        edges,
        xyz,
        pix,
        fpfh,
        box,
    )


def roi_samples(
    frame: SimFrame, cfg: PipelineConfig, hcfg: HardnessConfig, source: tuple = ()
) -> list[RoiSample]:
    """A close-up's target RoI; in a wide view the RoI of every visible fruit the pepper
    detector would be asked to find (at least `pepper.min_area_px` pixels), each with its
    instance id appended to `source`."""
    if frame.scene.view != "wide":
        s = roi_sample(frame, cfg, hcfg, source)
        return [] if s is None else [s]
    out = []
    for f in frame.fruits:
        if f["fruit_visible_pixels"] >= cfg.pepper.min_area_px:
            box = Box(*f["box"])
            s = roi_sample(
                frame, cfg, hcfg, (*source, f["fruit_instance"]), (box, f["fruit_instance"])
            )
            if s is not None:
                out.append(s)
    return out


def pepper_pixels(frame: SimFrame, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """A seeded sample of a frame's pixels: HSV and whether each is fruit (any fruit)."""
    hsv = rgb_to_hsv(frame.rendered.colour).reshape(-1, 3)
    fruit = (frame.rendered.parts == FRUIT).ravel()
    pick = rng.choice(len(hsv), min(n, len(hsv)), replace=False)
    return hsv[pick], fruit[pick]


# ------------------------------------------------------------------------------ fitted models


class FitError(ValueError):
    """A rule or model cannot be fitted on the fit frames (e.g. no peduncle pixel in them)."""


@dataclass
class CueModels:
    """The models the fitted rules share, all fitted on the fit frames."""

    colour: PepperModel | None  # HSV naive Bayes, peduncle against the labelled negatives
    pepper: PepperModel  # HSV naive Bayes, fruit against the rest: the filter's step 3
    svm: SvmModel | None  # RBF SVM on the 33 FPFH bins (the PFH-SVM detector without colour)
    errors: dict[str, str] = field(default_factory=dict)


def _labelled(samples: list[RoiSample], of: Callable[[RoiSample], np.ndarray], points: bool):
    """Pooled values `of(sample)` and labels of the labelled pixels (or points) of `samples`."""
    vals, labs = [], []
    for s in samples:
        lab = s.point_labels if points else s.labels
        keep = (lab == POSITIVE) | (lab == NEGATIVE)
        vals.append(np.asarray(of(s))[keep])
        labs.append(lab[keep])
    if not vals:
        return np.zeros(0), np.zeros(0, np.uint8)
    return np.concatenate(vals), np.concatenate(labs)


def fit_cue_models(
    samples: list[RoiSample],
    pepper_sample: tuple[np.ndarray, np.ndarray],
    cfg: PipelineConfig,
    hcfg: HardnessConfig,
) -> CueModels:
    """The pepper verdict, the peduncle colour model and the FPFH-only SVM (seeded samples);
    a model that cannot be fitted is None, with the reason in `errors`."""
    rng = np.random.default_rng(hcfg.seed)
    pepper = PepperModel.fit(*pepper_sample, cfg.pepper, threshold=None)  # best pixel F1
    errors, colour, svm = {}, None, None
    hsv, lab = _labelled(samples, lambda s: rgb_to_hsv(s.colour), points=False)
    if len(lab) > cfg.colour.train_pixels:  # bounded like the colour-only detector's fit
        pick = np.sort(rng.choice(len(lab), cfg.colour.train_pixels, replace=False))
        hsv, lab = hsv[pick], lab[pick]
    bins = {f: getattr(cfg.colour, f) for f in ("hue_bins", "saturation_bins", "value_bins")}
    try:
        colour = PepperModel.fit(
            hsv, lab == POSITIVE, replace(cfg.pepper, **bins, smoothing=cfg.colour.smoothing), 0.0
        )
    except ValueError as exc:
        errors["colour"] = str(exc)
    fpfh = [s.fpfh for s in samples if s.fpfh is not None]
    if fpfh:
        labels = np.concatenate([s.point_labels for s in samples if s.fpfh is not None])
        try:
            svm = fit_svm(np.concatenate(fpfh), labels, cfg.svm, hcfg.seed).model
        except ValueError as exc:
            errors["svm"] = str(exc)
    else:
        errors["svm"] = "no FPFH features"
    return CueModels(colour, pepper, svm, errors)


def add_cues(sample: RoiSample, models: CueModels, cfg: PipelineConfig) -> RoiSample:
    hsv = rgb_to_hsv(sample.colour)
    pt_hsv = hsv[sample.pix[:, 0], sample.pix[:, 1]]
    sample.cues = Cues(
        models.colour.log_odds_hsv(hsv) if models.colour is not None else None,
        models.pepper.log_odds_hsv(pt_hsv) > models.pepper.threshold,
        models.svm.decision_function(sample.fpfh, cfg.svm.score_batch, cfg.svm.threads)
        if models.svm is not None and sample.fpfh is not None
        else None,
    )
    return sample


# ------------------------------------------------------------------------------ fitted objects


@dataclass(frozen=True)
class ThresholdFit:
    threshold: float  # predicted positive at score >= threshold
    fit_f1: float  # on the fit frames

    def describe(self) -> str:
        return f"score >= {self.threshold:.3g}"


@dataclass(frozen=True)
class EdgeFit:
    window_px: int
    threshold: float  # relative local depth range
    fit_f1: float

    def describe(self) -> str:
        return f"range/depth >= {self.threshold:.3g} over {self.window_px} px"


@dataclass(frozen=True)
class CylinderFit:
    radius_m: float
    bottom_m: float  # along up from the estimated fruit top
    height_m: float
    fit_f1: float

    def describe(self) -> str:
        b = self.bottom_m * 1000
        return f"r {self.radius_m * 1000:.0f} mm, {b:+.0f}..{b + self.height_m * 1000:+.0f} mm"


def threshold_candidates(scores: np.ndarray, size: int) -> np.ndarray:
    finite = np.asarray(scores, np.float64)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return np.zeros(1)
    return np.unique(np.quantile(finite, np.linspace(0.0, 1.0, size), method="lower"))


def best_threshold(
    scores: np.ndarray, labels: np.ndarray, size: int, missed: int = 0
) -> ThresholdFit:
    """The candidate threshold of best pooled F1 (score >= t positive) over labelled items;
    `missed` positives have no score (no depth) and count as false negatives at every one."""
    scores, labels = np.asarray(scores, np.float64), np.asarray(labels)
    pos = np.sort(scores[labels == POSITIVE])
    neg = np.sort(scores[labels == NEGATIVE])
    if pos.size == 0:
        raise FitError("no peduncle pixel or point in the fit frames")
    grid = threshold_candidates(np.concatenate([pos, neg]), size)
    tp = pos.size - np.searchsorted(pos, grid, "left")
    fp = neg.size - np.searchsorted(neg, grid, "left")
    c = pr_curve(grid, tp, fp, pos.size - tp + missed)
    return ThresholdFit(c.best_threshold, c.best_f1)


def _need(x, what: str):
    if x is None:
        raise FitError(f"no {what} model (see fit errors)")
    return x


# -------------------------------------------------------------------------------------- rules


def _depthless(samples: list[RoiSample]) -> int:
    return sum(s.depthless_positives for s in samples)


def fit_colour(samples: list[RoiSample], cfg: PipelineConfig, hcfg: HardnessConfig):
    scores, labels = _labelled(samples, lambda s: _need(s.cues.colour, "colour"), points=False)
    return best_threshold(scores, labels, hcfg.threshold_grid_size)


def predict_colour(fit: ThresholdFit, s: RoiSample, cfg: PipelineConfig) -> np.ndarray:
    return s.cues.colour >= fit.threshold


def through_filter(
    samples: list[RoiSample], score: Callable[[RoiSample], np.ndarray], cfg, hcfg
) -> ThresholdFit:
    """The threshold of best pooled F1 after the 5-step filter over the fit frames' points."""
    scores, labels = _labelled(samples, score, points=True)
    if not (labels == POSITIVE).any():
        raise FitError("no peduncle point in the fit frames")
    grid = threshold_candidates(scores, hcfg.threshold_grid_size)
    tp, fp, fn = (np.zeros(len(grid), np.int64) for _ in range(3))
    for s in samples:
        curve = filter_curve(
            s.xyz, score(s), s.cues.is_pepper, s.box, s.point_labels, grid, cfg.filter
        )
        tp += [c.tp for c in curve.filtered]
        fp += [c.fp for c in curve.filtered]
        fn += [c.fn + s.depthless_positives for c in curve.filtered]
    c = pr_curve(grid, tp, fp, fn)
    return ThresholdFit(c.best_threshold, c.best_f1)


def filtered(s: RoiSample, scores: np.ndarray, threshold: float, cfg: PipelineConfig):
    """The points the method's filter keeps (its largest cluster) at `threshold`."""
    r = filter_peduncle(s.xyz, scores, s.cues.is_pepper, s.box, cfg.filter, threshold)
    return r.kept["cluster"]


def fit_colour_filter(samples, cfg, hcfg):
    return through_filter(samples, lambda s: _need(s.point_colour, "colour"), cfg, hcfg)


def predict_colour_filter(fit: ThresholdFit, s: RoiSample, cfg) -> np.ndarray:
    return filtered(s, s.point_colour, fit.threshold, cfg)


def fit_svm_rule(samples, cfg, hcfg):
    scores, labels = _labelled(samples, lambda s: _need(s.cues.svm, "SVM"), points=True)
    return best_threshold(scores, labels, hcfg.threshold_grid_size, _depthless(samples))


def predict_svm(fit: ThresholdFit, s: RoiSample, cfg) -> np.ndarray:
    return s.cues.svm >= fit.threshold


def fit_svm_filter(samples, cfg, hcfg):
    return through_filter(samples, lambda s: _need(s.cues.svm, "SVM"), cfg, hcfg)


def predict_svm_filter(fit: ThresholdFit, s: RoiSample, cfg) -> np.ndarray:
    return filtered(s, s.cues.svm, fit.threshold, cfg)


def cylinder_coordinates(s: RoiSample, cfg: PipelineConfig) -> tuple[np.ndarray, np.ndarray]:
    """Each point's height along up above the estimated fruit top (pose.py's heuristic: the 3D
    box's centre pushed back by `pose.heuristic_push_radii`) and its distance from that axis;
    NaN without a 3D box."""
    n = len(s.xyz)
    if s.box is None:
        return np.full(n, np.nan), np.full(n, np.nan)
    top = fruit_top(s.box, cfg.pose.heuristic_push_radii)
    up = s.box.axes[2]
    v = np.asarray(s.xyz, np.float64) - top
    height = v @ up
    return height, np.linalg.norm(v - height[:, None] * up, axis=1)


def in_cylinder(height, radial, radius, bottom, top) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return (radial <= radius) & (height >= bottom) & (height <= top)


def fit_cylinder(samples, cfg, hcfg) -> CylinderFit:
    """Grid search of radius, bottom and height for the best pooled F1 on the fit points."""
    hr = [cylinder_coordinates(s, cfg) for s in samples]
    keep = [(s.point_labels == POSITIVE) | (s.point_labels == NEGATIVE) for s in samples]
    lab = np.concatenate([s.point_labels[k] for s, k in zip(samples, keep, strict=True)])
    height = np.concatenate([h[k] for (h, _), k in zip(hr, keep, strict=True)])
    radial = np.concatenate([r[k] for (_, r), k in zip(hr, keep, strict=True)])
    if not (lab == POSITIVE).any():
        raise FitError("no peduncle point in the fit frames")
    missed = Counts(0, 0, _depthless(samples))
    best = None
    for r in hcfg.cylinder_radii_m:
        near = in_cylinder(height, radial, r, -np.inf, np.inf)
        for b in hcfg.cylinder_bottoms_m:
            for h in hcfg.cylinder_heights_m:
                pred = near & in_cylinder(height, radial, np.inf, b, b + h)
                f1 = (counts(pred, lab) + missed).f1
                if best is None or f1 > best.fit_f1:
                    best = CylinderFit(r, b, h, f1)
    return best


def predict_cylinder(fit: CylinderFit, s: RoiSample, cfg) -> np.ndarray:
    h, r = cylinder_coordinates(s, cfg)
    return in_cylinder(h, r, fit.radius_m, fit.bottom_m, fit.bottom_m + fit.height_m)


def _edge_score(s: RoiSample, window: int, green: bool) -> np.ndarray:
    e = np.nan_to_num(s.edges[window], nan=-np.inf)
    return np.where(green_pixels(s.colour), e, -np.inf) if green else e


def _fit_edges(samples, hcfg, green: bool) -> EdgeFit:
    best = None
    for w in hcfg.edge_windows_px:
        scores, labels = _labelled(samples, lambda s, w=w: _edge_score(s, w, green), points=False)
        t = best_threshold(scores, labels, hcfg.threshold_grid_size)
        if best is None or t.fit_f1 > best.fit_f1:
            best = EdgeFit(w, t.threshold, t.fit_f1)
    return best


def fit_edge(samples, cfg, hcfg):
    return _fit_edges(samples, hcfg, green=False)


def predict_edge(fit: EdgeFit, s: RoiSample, cfg) -> np.ndarray:
    return _edge_score(s, fit.window_px, green=False) >= fit.threshold


def fit_green_edge(samples, cfg, hcfg):
    return _fit_edges(samples, hcfg, green=True)


def predict_green_edge(fit: EdgeFit, s: RoiSample, cfg) -> np.ndarray:
    return _edge_score(s, fit.window_px, green=True) >= fit.threshold


def predict_constant_filter(fit, s: RoiSample, cfg) -> np.ndarray:
    return filtered(s, np.ones(len(s.xyz)), 1.0, cfg)


def _no_fit(samples, cfg, hcfg):
    return None


@dataclass(frozen=True)
class Rule:
    unit: str  # what it predicts on: "pixels", or "points" (the pixels with depth)
    fit: Callable[[list[RoiSample], PipelineConfig, HardnessConfig], object | None]
    predict: Callable[[object | None, RoiSample, PipelineConfig], np.ndarray]
    uses_fit: bool = True  # depends on the fit frames (its own fit, or the filter's pepper model)


RULES: dict[str, Rule] = {
    "every green pixel is peduncle": Rule(
        "pixels", _no_fit, lambda f, s, cfg: green_pixels(s.colour), uses_fit=False
    ),
    "every RoI pixel is peduncle": Rule(
        "pixels", _no_fit, lambda f, s, cfg: np.ones(s.labels.shape, bool), uses_fit=False
    ),
    "learned colour per pixel": Rule("pixels", fit_colour, predict_colour),
    "learned colour per point + filter": Rule("points", fit_colour_filter, predict_colour_filter),
    "FPFH-only SVM per point": Rule("points", fit_svm_rule, predict_svm),
    "FPFH-only SVM + filter": Rule("points", fit_svm_filter, predict_svm_filter),
    "cylinder above the fruit top": Rule("points", fit_cylinder, predict_cylinder),
    "depth edge": Rule("pixels", fit_edge, predict_edge),
    "green depth edge": Rule("pixels", fit_green_edge, predict_green_edge),
    "every point + filter": Rule("points", _no_fit, predict_constant_filter),
}


# -------------------------------------------------------------------------------- orchestration


@dataclass
class RuleResult:
    counts: Counts
    fit: object | None  # the fitted dataclass (None: fixed rule)
    error: str | None = None  # why the rule could not be fitted (it then predicts nothing)


def fit_rules(
    samples: list[RoiSample], cfg: PipelineConfig, hcfg: HardnessConfig
) -> dict[str, tuple[object | None, str | None]]:
    """Each rule's fitted object (or None) and the reason it could not be fitted (or None)."""
    out = {}
    for name, rule in RULES.items():
        try:
            out[name] = (rule.fit(samples, cfg, hcfg), None)
        except FitError as exc:
            out[name] = (None, str(exc))
    return out


def score_rules(
    samples: Iterable[RoiSample], fits: dict[str, tuple], cfg: PipelineConfig
) -> dict[str, RuleResult]:
    """Pooled counts of every rule on `samples` (with cues), never used for fitting."""
    total = {name: Counts(0, 0, 0) for name in RULES}
    for s in samples:
        for name, rule in RULES.items():
            fit, error = fits[name]
            if error:
                pred = np.zeros(s.labels.shape, bool)
            else:
                pred = rule.predict(fit, s, cfg)
                pred = s.to_pixels(pred) if rule.unit == "points" else pred
            total[name] = total[name] + counts(pred, s.labels)
    return {n: RuleResult(c, fits[n][0], fits[n][1]) for n, c in total.items()}


Source = tuple  # (seed, cultivar, site, recording, frame index): where a frame came from


def sim_frames(
    seed: int,
    cultivar: str,
    sites: list[str],
    recordings: int,
    frames_per_recording: int,
    cfg: PipelineConfig,
    on_frame: Callable[[str], None] | None = None,
    view: str = "closeup",
    appearance: Appearance | None = None,
    structure: Structure | str | None = None,
) -> Iterator[tuple[Source, SimFrame]]:
    """The frames of `recordings` simulated recordings (sites taken in turn), with their source;
    `structure` the plant's (`sim.structure`, default none)."""
    for r in range(recordings):
        site = sites[r % len(sites)]
        for f in simulate_recording(
            seed,
            cultivar,
            site,
            r,
            frames_per_recording,
            cfg.camera,
            cfg.annotation,
            view,
            appearance,
            structure,
        ):
            if on_frame:
                on_frame(cultivar)
            yield (seed, cultivar, site, r, f.index), f


def rule_counts(
    fit_frames: Iterable[tuple[Source, SimFrame]],
    score_frames: Iterable[tuple[Source, SimFrame]],
    cfg: PipelineConfig = PipelineConfig(),
    hcfg: HardnessConfig = HardnessConfig(),
) -> tuple[dict[str, RuleResult], int]:
    """Fit every rule on `fit_frames`, then score it on `score_frames` (streamed: one RoI in
    memory at a time); also the number of fit RoIs. A frame in both is refused."""
    rng = np.random.default_rng(hcfg.seed)
    fit_samples, hsv, fruit, fit_sources = [], [], [], set()
    for src, f in fit_frames:
        a, b = pepper_pixels(f, hcfg.pepper_pixels_per_frame, rng)
        hsv.append(a)
        fruit.append(b)
        fit_sources.add(src)
        fit_samples.extend(roi_samples(f, cfg, hcfg, src))
    if not hsv:
        raise FitError("no fit frames")
    models = fit_cue_models(fit_samples, (np.concatenate(hsv), np.concatenate(fruit)), cfg, hcfg)
    for s in fit_samples:
        add_cues(s, models, cfg)
    fits = fit_rules(fit_samples, cfg, hcfg)
    if models.errors:  # say why a model is missing
        why = "; ".join(f"{k}: {v}" for k, v in models.errors.items())
        fits = {n: (f, f"{e} ({why})" if e else e) for n, (f, e) in fits.items()}
    n_fit = len(fit_samples)
    del fit_samples

    def scored() -> Iterator[RoiSample]:
        for src, f in score_frames:
            if src in fit_sources:
                raise ValueError(f"frame {src} is both fitted on and scored")
            for s in roi_samples(f, cfg, hcfg, src):
                yield add_cues(s, models, cfg)

    return score_rules(scored(), fits, cfg), n_fit


def result_dict(r: RuleResult, unit: str, fitted_on: dict | None) -> dict:
    """A rule's figures as JSON: counts, precision / recall / F1, and what was fitted, on what."""
    c = r.counts
    fit = asdict(r.fit) if r.fit is not None else None
    return {
        "precision": c.precision,
        "recall": c.recall,
        "f1": c.f1,
        "tp": c.tp,
        "fp": c.fp,
        "fn": c.fn,
        "unit": unit,
        "threshold": fit.get("threshold") if fit else None,
        "fit": fit,
        "fit_error": r.error,
        "fitted_on": fitted_on,
    }


def describe_fit(result: dict) -> str:
    """One line for a rule's fitted parameters (a table cell)."""
    if result.get("fit_error"):
        return "not fitted"
    fit = result.get("fit")
    if not fit:
        return "-"
    cls = {"window_px": EdgeFit, "radius_m": CylinderFit}
    kind = next((c for k, c in cls.items() if k in fit), ThresholdFit)
    return kind(**fit).describe()


def best_rule(results_for_cultivar: dict[str, dict]) -> tuple[str, float]:
    """The rule with the highest F1 in one cultivar's {rule: figures} (the first of ties)."""
    if not results_for_cultivar:
        raise ValueError("best_rule: no rules")
    name = max(results_for_cultivar, key=lambda n: results_for_cultivar[n]["f1"])
    return name, float(results_for_cultivar[name]["f1"])


def hardness(
    cultivars: Iterable[str],
    sites: list[str],
    recordings: int,
    frames_per_recording: int,
    seed: int,
    cfg: PipelineConfig,
    on_frame: Callable[[str], None] | None = None,
    hcfg: HardnessConfig = HardnessConfig(),
    view: str = "closeup",
    appearance: Appearance | str | None = None,
    structure: Structure | str | None = None,
) -> dict[str, dict[str, dict]]:
    """{cultivar: {rule: precision, recall, f1, tp, fp, fn, unit, threshold, fit, fit_error,
    fitted_on}} of every rule, scored on `recordings` simulated recordings per cultivar with
    `seed` (sites taken in turn) and fitted per cultivar on as many with seed + the config's
    offset; `on_frame(cultivar)` after each frame simulated (fit and scored). `view` and
    `appearance` as `peduncle simulate`'s; in wide views every visible fruit gives a RoI (and
    `frames` under `fitted_on` counts the fit RoIs); `structure` the plant's, fit and scored
    frames alike (`sim.structure`: none, the default, fork, calyx, fork,calyx or all)."""
    from .appearance import parse_appearance

    fit_seed = seed + hcfg.fit_seed_offset
    if not isinstance(appearance, Appearance):
        appearance = parse_appearance(appearance, view)
    plant = parse_structure(structure)  # a bad value: refused before any frame
    results = {}
    for cultivar in cultivars:
        sim = (sites, recordings, frames_per_recording, cfg, on_frame, view, appearance, plant)
        res, n_fit = rule_counts(
            sim_frames(fit_seed, cultivar, *sim), sim_frames(seed, cultivar, *sim), cfg, hcfg
        )
        fitted_on = {"seed": fit_seed, "recordings": recordings, "frames": n_fit}
        results[cultivar] = {
            name: result_dict(r, RULES[name].unit, fitted_on if RULES[name].uses_fit else None)
            for name, r in res.items()
        }
    return results
