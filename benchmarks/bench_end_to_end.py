"""End to end: a simulated field trip through ingest -> build -> detect (both models), without
training, in frames/s, and how the cost grows with the trip's size.

A trip of 4 recordings per cultivar (fixed seed) is simulated once; the 1x, 2x and 4x sizes
are its first 1, 2 and 4 recordings per cultivar (so the larger trips contain the smaller and
frames per recording stay the same). The models (pepper HSV, PFH-SVM, MiniInception) are the
small ones `common.trained` fits on another simulated trip, outside any timing, and are copied
into each run's fresh storage root, so no step trains anything. Each timed run is
`ingest_paths` -> `build` (with features) -> `detect` per model into a fresh root.

Records: frames/s at 4x beside the ingest step alone (the floor the pipeline sits on), and
seconds per frame at 1x, 2x and 4x, the 2x and 4x ones beside 1x, so their ratio is the growth
of the per-frame cost (1.0: flat). The notes split each size into its steps and fit
t(frames) = fixed + marginal * frames, so a per-frame cost that falls with size (fixed costs
spread over more frames) can be told from one that rises (work that grows faster than the
data). `notes.profile` is the share of each step in the 4x run, and of build's normals + FPFH.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from peduncle import build as B
from peduncle import detect as D
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.sim.trip import TripSpec, write_trip
from peduncle.storage import Storage

from .common import Record, median_spread, scratch_dir, trained

SIZES = (1, 2, 4)  # recordings per cultivar
FLAT_WITHIN = 0.25  # the 4x/1x per-frame ratio counted as flat (timings here are noisy)
STEPS = ("ingest", "build", "detect_pfh_svm", "detect_miniinception")


def _recordings(trip: Path, per_cultivar: int) -> list[Path]:
    """The first `per_cultivar` recordings of each cultivar (files are named
    <cultivar>_<site>_<trip>_r<index>.mcap by the simulator)."""
    files = sorted((trip / "recordings").glob("*.mcap"))
    index = {f: int(f.stem.rsplit("_r", 1)[1]) for f in files}
    return [f for f in files if index[f] < per_cultivar]


def pipeline(paths: list[Path], annotations: Path, root: Path, models: Path, tr) -> dict:
    """One timed run into a fresh storage root: seconds per step and what was made."""
    storage = Storage(root)
    shutil.copytree(models, storage.models_path())
    out = {}
    t0 = time.perf_counter()
    ing = ingest_paths(paths, storage, IngestOptions(annotations=str(annotations)))
    t1 = time.perf_counter()
    built = B.build(storage, tr.cfg)
    t2 = time.perf_counter()
    svm = D.detect(storage, tr.svm, tr.cfg)
    t3 = time.perf_counter()
    cnn = D.detect(storage, tr.cnn, tr.cfg)
    t4 = time.perf_counter()
    bad = [s.error for s in ing if not s.ok] + built.errors + svm.errors + cnn.errors
    if bad:
        raise RuntimeError(f"end-to-end run failed: {bad[:3]}")
    out["seconds"] = dict(zip(STEPS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True))
    out["total"] = t4 - t0
    out["build_features"] = built.feature_seconds  # normals + FPFH (Open3D), inside build
    out["frames"] = sum(s.frames for s in ing)
    out["rois"] = built.rois
    out["points"] = built.points
    out["detections"] = svm.rois + cnn.rois
    return out


def growth_notes(frames: dict[int, int], total: dict[int, float], steps: dict) -> dict:
    """Per-frame growth 4x/1x overall and per step, the fixed + marginal fit, and a verdict."""
    lo, hi = min(frames), max(frames)
    per = {k: total[k] / frames[k] for k in frames}
    ratio = per[hi] / per[lo]
    n = np.array([frames[k] for k in sorted(frames)], float)
    t = np.array([total[k] for k in sorted(frames)], float)
    marginal, fixed = np.polyfit(n, t, 1)
    by_step = {
        s: (steps[hi][s] / frames[hi]) / (steps[lo][s] / frames[lo]) if steps[lo][s] > 0 else None
        for s in STEPS
    }
    flat = abs(ratio - 1.0) <= FLAT_WITHIN
    if flat:
        why = f"flat: per-frame time at {hi}x is {ratio:.2f}x that at {lo}x"
    else:
        worst = max(by_step, key=lambda s: abs((by_step[s] or 1.0) - 1.0))
        direction = "falls" if ratio < 1 else "grows"
        cause = (
            f"fixed costs per run (fit: {fixed:.2f} s per run) spread over more frames"
            if ratio < 1
            else "work that grows faster than the frames"
        )
        why = (
            f"not flat: per-frame time {direction} to {ratio:.2f}x from {lo}x to {hi}x, most in "
            f"{worst} ({by_step[worst]:.2f}x); likely {cause}"
        )
    return {
        "per_frame_ratio_4x_1x": ratio,
        "per_frame_ratio_by_step": by_step,
        "fit_fixed_s_per_run": float(fixed),
        "fit_marginal_s_per_frame": float(marginal),
        "flat": flat,
        "flat_within": FLAT_WITHIN,
        "verdict": why,
    }


def run(quick: bool = False) -> list[Record]:
    tr = trained(quick)
    frames_per_recording = 1 if quick else 3
    repeats = 1 if quick else 3  # quick only checks that it runs
    work = scratch_dir("bench-e2e-")
    trip = work / "trip"
    spec = TripSpec(
        cultivars=("ducati", "mercuno"),
        sites=("cleveland", "giru"),
        recordings=max(SIZES),
        frames_per_recording=frames_per_recording,
        seed=2468,
    )
    write_trip(trip, spec)
    annotations = trip / "annotations"
    runs: dict[int, list[dict]] = {k: [] for k in SIZES}
    counter = iter(range(10_000))

    def once(k: int) -> dict:
        root = work / f"run-{next(counter)}"
        try:
            return pipeline(_recordings(trip, k), annotations, root, tr.models_dir, tr)
        finally:
            shutil.rmtree(root, ignore_errors=True)

    once(SIZES[0])  # warm-up: first calls (imports, thread pools, Open3D, model loading)
    for _ in range(repeats):  # sizes interleaved, so a busy spell hits all of them alike
        for k in SIZES:
            runs[k].append(once(k))
    frames = {k: runs[k][0]["frames"] for k in SIZES}
    med, spread = {}, {}
    for k in SIZES:
        med[k], spread[k] = median_spread([r["total"] for r in runs[k]])
    steps = {
        k: {s: float(np.median([r["seconds"][s] for r in runs[k]])) for s in STEPS} for k in SIZES
    }
    growth = growth_notes(frames, med, steps)
    sizes_notes = {
        f"{k}x": {
            "frames": frames[k],
            "recordings": 2 * k,
            "rois": runs[k][0]["rois"],
            "points": runs[k][0]["points"],
            "detections": runs[k][0]["detections"],
            "s_per_frame": med[k] / frames[k],
            "step_s_per_frame": {s: steps[k][s] / frames[k] for s in STEPS},
            "spread": spread[k],
        }
        for k in SIZES
    }
    hi = max(SIZES)
    features_hi = float(np.median([r["build_features"] for r in runs[hi]]))
    profile = {f"{s}_share": steps[hi][s] / med[hi] for s in STEPS}
    profile["build_features_share"] = features_hi / med[hi]  # part of build's share
    ingest_s, ingest_spread = median_spread([r["seconds"]["ingest"] for r in runs[hi]])
    common = {"frames_per_recording": frames_per_recording, "seed": spec.seed}
    records = [
        Record(
            "end_to_end.frames_per_s",
            frames[hi] / med[hi],
            "frames/s",
            baseline=frames[hi] / ingest_s,
            baseline_name="ingest step alone",
            spread=spread[hi],
            runs=repeats,
            notes={
                **common,
                "size": f"{hi}x",
                "frames": frames[hi],
                "steps": list(STEPS),
                "excluded": "simulation and training (models copied in before the timing)",
                "baseline_spread": ingest_spread,
                "sizes": sizes_notes,
                "profile": profile,
                **growth,
            },
        )
    ]
    lo = SIZES[0]
    for k in SIZES:
        records.append(
            Record(
                f"end_to_end.s_per_frame_{k}x",
                med[k] / frames[k],
                "s/frame",
                baseline=None if k == lo else med[lo] / frames[lo],
                baseline_name=None if k == lo else f"{lo}x s/frame",
                spread=spread[k],
                runs=repeats,
                notes={**common, **sizes_notes[f"{k}x"]}
                | ({"verdict": growth["verdict"]} if k == hi else {}),
            )
        )
    return records
