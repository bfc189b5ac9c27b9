"""Detection speed on a simulated trip made here (fixed seed), with small trained models:

- the 5-step filter at the operating threshold plus the 50-threshold grid, RoIs/s;
- PFH-SVM features (normals + FPFH over the RoI's scene) plus scoring, points/s, beside the
  published deployment's 1,248 points/s;
- MiniInception dense scoring of the RoI crops, RoI pixels/s (published: 1,704 points/s on a
  GTX 1070); the patch-by-patch baseline is in `bench_models`.
"""

from __future__ import annotations

import tempfile

import numpy as np

from peduncle import build as B
from peduncle import detect as D
from peduncle import train as T
from peduncle.config import PipelineConfig
from peduncle.features import point_features, roi_features
from peduncle.geometry import Intrinsics
from peduncle.roi import Box

from .common import Record, frame_depths, ingested_trip, timed

PUBLISHED_SVM_POINTS_PER_S = 1248.0
PUBLISHED_CNN_POINTS_PER_S = 1704.0
SMALL = [
    "miniinception.epochs=1",
    "svm.c_grid=[10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=300",
    "svm.sample_per_class=1500",
]


def run(quick: bool = False) -> list[Record]:
    cfg = PipelineConfig.load(None, SMALL)
    repeats = 2 if quick else 3
    with tempfile.TemporaryDirectory(prefix="bench-detect-") as tmp:
        trip, storage = ingested_trip(tmp, 2 if quick else 5, seed=4321)
        B.build(storage, cfg, fruit_labels=trip / "ground_truth")
        svm = D.load_model(storage, T.train("pfh-svm", storage, cfg).name)
        cnn = D.load_model(storage, T.train("miniinception", storage, cfg).name)
        rois = storage.read("rois").to_pylist()
        points = {(p["stamp_ns"], p["pepper_index"]): p for p in storage.read("points").to_pylist()}
        frames, depth = frame_depths(storage)
        grid = D.threshold_grid(cfg)
        scored = [r for r in rois if (r["stamp_ns"], r["pepper_index"]) in points]
        n_points = sum(points[(r["stamp_ns"], r["pepper_index"])]["n_points"] for r in scored)

        # PFH-SVM: features from depth, then the decision function
        scores = {}

        def svm_all() -> None:
            for r in scored:
                key = (r["stamp_ns"], r["pepper_index"])
                f = frames[r["stamp_ns"]]
                k = Intrinsics(f["fx"], f["fy"], f["cx"], f["cy"])
                _, fpfh = roi_features(depth[r["stamp_ns"]], Box(**r["roi_box"]), k, cfg.features)
                hsv = np.asarray(points[key]["hsv"], np.uint8).reshape(-1, 3)
                scores[key] = D.sigmoid(svm.score(point_features(hsv, fpfh)))

        svm_s, svm_spread = timed(svm_all, repeats=repeats)

        # the filter at the operating threshold and over the grid
        t = D.operating_threshold(svm, cfg)

        def filter_all() -> None:
            for r in scored:
                key = (r["stamp_ns"], r["pepper_index"])
                D.detect_roi(r, points[key], scores[key], None, t, grid, cfg)

        filter_s, filter_spread = timed(filter_all, repeats=repeats)

        # MiniInception: dense scoring of every RoI crop
        crops = [B.decode_colour(r["colour_crop"]) for r in rois]
        pixels = sum(c.shape[0] * c.shape[1] for c in crops)
        cnn_s, cnn_spread = timed(lambda: cnn.score_crops(crops), repeats=repeats)
    return [
        Record(
            "detect.filter_50_thresholds",
            len(scored) / filter_s,
            "RoIs/s",
            spread=filter_spread,
            runs=repeats,
            notes={"rois": len(scored), "thresholds": len(grid), "target_rois_per_s": 20},
        ),
        Record(
            "detect.pfh_svm_features_and_scoring",
            n_points / svm_s,
            "points/s",
            baseline=PUBLISHED_SVM_POINTS_PER_S,
            baseline_name="published PFH-SVM points/s",
            spread=svm_spread,
            runs=repeats,
            notes={
                "points": n_points,
                "support_vectors": len(svm.model.support_vectors),
                "target_points_per_s": 20000,
                "baseline_is": "the paper's figure, not measured here",
            },
        ),
        Record(
            "detect.miniinception_dense_roi_pixels",
            pixels / cnn_s,
            "px/s",
            baseline=PUBLISHED_CNN_POINTS_PER_S,
            baseline_name="published CNN points/s (GPU)",
            spread=cnn_spread,
            runs=repeats,
            notes={
                "rois": len(crops),
                "pixels": pixels,
                "working_size": cfg.miniinception.working_size,
                "target_px_per_s": 500000,
                "baseline_is": "the paper's figure, not measured here",
            },
        ),
    ]
