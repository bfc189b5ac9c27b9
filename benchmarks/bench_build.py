"""Build speed: RoIs/s (pepper detection, RoI crops, 3D box, back-projection, Parquet writes;
no features) and the FPFH feature cost in points/s, on a simulated trip made here (fixed seed)."""

from __future__ import annotations

import tempfile

from peduncle import build as B
from peduncle.config import PipelineConfig
from peduncle.datasets import ROIS
from peduncle.features import roi_features
from peduncle.geometry import Intrinsics
from peduncle.pepper_model import load_pepper_model
from peduncle.roi import Box

from .common import Record, frame_depths, ingested_trip, timed


def run(quick: bool = False) -> list[Record]:
    cfg = PipelineConfig()
    with tempfile.TemporaryDirectory(prefix="bench-build-") as tmp:
        trip, storage = ingested_trip(tmp, 2 if quick else 6, seed=1234)
        plan = B.plan_build(storage, cfg, fruit_labels=trip / "ground_truth", with_features=False)
        model = load_pepper_model(storage, plan.pepper_model)[0]
        counts = {}

        def build_all() -> None:
            counts["rois"] = sum(B.build_part(storage, cfg, plan, p, model).rois for p in plan.todo)

        repeats = 2 if quick else 3
        seconds, spread = timed(build_all, repeats=repeats)
        frames, depth = frame_depths(storage)
        rois = storage.read(ROIS, columns=["stamp_ns", "roi_box"]).to_pylist()
        n_points = {}

        def features_all() -> None:
            total = 0
            for r in rois:
                f = frames[r["stamp_ns"]]
                k = Intrinsics(f["fx"], f["fy"], f["cx"], f["cy"])
                total += len(
                    roi_features(depth[r["stamp_ns"]], Box(**r["roi_box"]), k, cfg.features)[0]
                )
            n_points["n"] = total

        fpfh_s, fpfh_spread = timed(features_all, repeats=repeats, warmup=0 if quick else 1)
    n_frames = len(frames)
    return [
        Record(
            "build.rois_no_features",
            counts["rois"] / seconds,
            "RoIs/s",
            spread=spread,
            runs=repeats,
            notes={
                "frames": n_frames,
                "rois": counts["rois"],
                "frames_per_s": n_frames / seconds,
                "target_rois_per_s": 20,
            },
        ),
        Record(
            "build.fpfh",
            n_points["n"] / fpfh_s,
            "points/s",
            spread=fpfh_spread,
            runs=repeats,
            notes={
                "points": n_points["n"],
                "rois": len(rois),
                "normal_radius_m": cfg.features.normal_radius_m,
                "fpfh_radius_m": cfg.features.fpfh_radius_m,
            },
        ),
    ]
