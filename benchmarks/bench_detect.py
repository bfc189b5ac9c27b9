"""Detection speed on a simulated trip made here (fixed seed), with small trained models
(`common.trained`, trained outside any timing), each figure beside a baseline timed in the
same run:

- the 5-step filter at the operating threshold plus the 50-threshold grid (one maximum spanning
  forest per RoI), RoIs/s, beside the plain way: Open3D DBSCAN redone at each of the 50
  thresholds (`filter_peduncle` per threshold) on the same RoIs and scores;
- PFH-SVM features (normals + FPFH over the RoI's scene) plus scoring, points/s, beside the
  features alone (the floor scoring sits on); the published deployment's 1,248 points/s is in
  the notes;
- MiniInception dense scoring of the RoI crops, RoI pixels/s (published: 1,704 points/s on a
  GTX 1070, in the notes); the patch-by-patch baseline is in `bench_models`.
"""

from __future__ import annotations

import numpy as np

from peduncle import detect as D
from peduncle.codecs import decode_colour
from peduncle.datasets import POINTS, ROIS
from peduncle.detectors.common import sigmoid
from peduncle.detectors.miniinception import MiniInceptionDetector
from peduncle.detectors.pfh_svm import PfhSvmDetector
from peduncle.features import point_features, roi_features
from peduncle.filtering import filter_peduncle
from peduncle.geometry import Intrinsics
from peduncle.pose import cutting_pose
from peduncle.roi import Box

from .common import Record, frame_depths, timed, trained

PUBLISHED_SVM_POINTS_PER_S = 1248.0
PUBLISHED_CNN_POINTS_PER_S = 1704.0


def _naive_roi(roi: dict, p: dict, scores: np.ndarray, t: float, grid, cfg) -> int:
    """The filter and pose of `detect_roi`, with the grid done the plain way: DBSCAN at each
    threshold. Returns the final cluster sizes' sum (so nothing is optimised away)."""
    box = D.box3d(roi)
    xyz = np.asarray(p["xyz"], np.float32).reshape(-1, 3)
    is_pepper = np.asarray(p["is_pepper"], bool)
    result = filter_peduncle(xyz, scores, is_pepper, box, cfg.filter, t)
    sizes = sum(
        len(filter_peduncle(xyz, scores, is_pepper, box, cfg.filter, g).cluster) for g in grid
    )
    cutting_pose(xyz[result.cluster], np.asarray(roi["up"]), box.centre if box else None)
    return sizes + len(result.cluster)


def run(quick: bool = False) -> list[Record]:
    tr = trained(quick)
    cfg, storage = tr.cfg, tr.storage
    repeats = 2 if quick else 3
    svm = D.load_model(storage, tr.svm)
    cnn = D.load_model(storage, tr.cnn)
    assert isinstance(svm, PfhSvmDetector) and isinstance(cnn, MiniInceptionDetector)
    rois = storage.read(ROIS).to_pylist()
    points = {(p["stamp_ns"], p["pepper_index"]): p for p in storage.read(POINTS).to_pylist()}
    frames, depth = frame_depths(storage)
    grid = D.threshold_grid(cfg)
    scored = [r for r in rois if (r["stamp_ns"], r["pepper_index"]) in points]
    n_points = sum(points[(r["stamp_ns"], r["pepper_index"])]["n_points"] for r in scored)

    # PFH-SVM: features from depth, then the decision function; beside it the features alone
    scores = {}

    def features(r: dict) -> np.ndarray:
        f = frames[r["stamp_ns"]]
        k = Intrinsics(f["fx"], f["fy"], f["cx"], f["cy"])
        return roi_features(depth[r["stamp_ns"]], Box(**r["roi_box"]), k, cfg.features)[1]

    def svm_all() -> None:
        for r in scored:
            key = (r["stamp_ns"], r["pepper_index"])
            hsv = np.asarray(points[key]["hsv"], np.uint8).reshape(-1, 3)
            scores[key] = sigmoid(svm.decision(point_features(hsv, features(r))))

    def features_all() -> None:
        for r in scored:
            features(r)

    svm_s, svm_spread = timed(svm_all, repeats=repeats)
    feat_s, feat_spread = timed(features_all, repeats=repeats, warmup=0)

    # the filter at the operating threshold and over the grid, beside DBSCAN per threshold
    t = D.operating_thresholds(svm, cfg)[1]
    fast, naive = [], []

    def filter_all() -> None:
        fast[:] = [
            D.detect_roi(r, points[k], scores[k], None, t, grid, cfg)["filtered_tp"]
            for r in scored
            for k in [(r["stamp_ns"], r["pepper_index"])]
        ]

    def naive_all() -> None:
        naive[:] = [
            _naive_roi(r, points[k], scores[k], t, grid, cfg)
            for r in scored
            for k in [(r["stamp_ns"], r["pepper_index"])]
        ]

    filter_s, filter_spread = timed(filter_all, repeats=repeats)
    naive_s, naive_spread = timed(naive_all, repeats=repeats, warmup=0)

    # MiniInception: dense scoring of every RoI crop
    crops = [decode_colour(r["colour_crop"]) for r in rois]
    pixels = sum(c.shape[0] * c.shape[1] for c in crops)
    cnn_s, cnn_spread = timed(lambda: cnn.score_crops(crops), repeats=repeats)
    return [
        Record(
            "detect.filter_50_thresholds",
            len(scored) / filter_s,
            "RoIs/s",
            baseline=len(scored) / naive_s,
            baseline_name="DBSCAN at each threshold",
            spread=filter_spread,
            runs=repeats,
            notes={
                "rois": len(scored),
                "points": n_points,
                "thresholds": len(grid),
                "timed": "filter at the operating threshold + 50-threshold curve + cutting pose",
                "baseline_spread": naive_spread,
                "target_rois_per_s": 20,
            },
        ),
        Record(
            "detect.pfh_svm_features_and_scoring",
            n_points / svm_s,
            "points/s",
            baseline=n_points / feat_s,
            baseline_name="features alone",
            spread=svm_spread,
            runs=repeats,
            notes={
                "points": n_points,
                "rois": len(scored),
                "support_vectors": len(svm.model.support_vectors),
                "baseline_spread": feat_spread,
                "target_points_per_s": 20000,
                "published": {
                    "figure": PUBLISHED_SVM_POINTS_PER_S,
                    "unit": "points/s",
                    "what": "the paper's PFH-SVM deployment, not measured here",
                },
            },
        ),
        Record(
            "detect.miniinception_dense_roi_pixels",
            pixels / cnn_s,
            "px/s",
            spread=cnn_spread,
            runs=repeats,
            notes={
                "rois": len(crops),
                "pixels": pixels,
                "working_size": cfg.miniinception.working_size,
                "target_px_per_s": 500000,
                "baseline_is": "patch-by-patch, in models.miniinception_dense",
                "published": {
                    "figure": PUBLISHED_CNN_POINTS_PER_S,
                    "unit": "points/s",
                    "what": "the paper's CNN on a GTX 1070 GPU, not measured here",
                },
            },
        ),
    ]
