"""Scale-out: the field-trip flow (no training) on a simulated trip with the local runner and
on Dask LocalClusters of 1 and 2 worker processes, wall seconds and frames/s, each into a fresh
storage root holding the same small models (copied in, so nothing trains).

    python -m peduncle_benchmarks.scaling [--quick] [--out bench-results/scaling.json]

Not part of `peduncle bench` (each run starts Prefect and a cluster: minutes, not seconds).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from .common import machine_facts, scratch_dir, trained


def _run(trip: Path, root: Path, models: Path, cfg: dict, runner: str, workers: int) -> float:
    from peduncle.storage import Storage
    from peduncle_flows.field_trip import field_trip_flow

    shutil.copytree(models, Storage(root).models_path())
    t0 = time.perf_counter()
    field_trip_flow(
        inbox=str(trip),
        storage=str(root),
        config=cfg,
        task_runner=runner,
        dask_workers=workers,
        models=["pfh-svm", "miniinception"],
    )
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m peduncle_benchmarks.scaling")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path("bench-results") / "scaling.json")
    args = p.parse_args(argv)
    from peduncle.sim.trip import TripSpec, write_trip

    tr = trained(args.quick)
    # the small models under the names the flow uses (the name is what resolves)
    models = scratch_dir("bench-scaling-models-") / "models"
    shutil.copytree(tr.models_dir, models)
    for kind, ref in (("pfh-svm", tr.svm), ("miniinception", tr.cnn)):
        name = ref.split("@")[0]
        if name != f"{kind}-all":
            shutil.copytree(models / name, models / f"{kind}-all")
    trip = scratch_dir("bench-scaling-trip-") / "trip"
    n = 1 if args.quick else 2
    write_trip(
        trip,
        TripSpec(
            cultivars=("ducati", "mercuno"),
            sites=("cleveland", "giru"),
            recordings=n,
            frames_per_recording=3 if args.quick else 6,
            seed=97531,
        ),
    )
    frames = 2 * n * (3 if args.quick else 6)
    cfg = tr.cfg.to_dict()
    cfg["evaluation"]["split"] = "all"  # a tiny trip may have no test recording
    results = {}
    for label, runner, workers in (
        ("local", "local", 0),
        ("dask-1", "dask", 1),
        ("dask-2", "dask", 2),
    ):
        root = scratch_dir(f"bench-scaling-{label}-") / "storage"
        s = _run(trip, root, models, cfg, runner, workers)
        results[label] = {"seconds": s, "frames": frames, "frames_per_s": frames / s}
        print(f"[scaling] {label}: {s:.1f} s, {frames / s:.2f} frames/s")
    speedup = results["dask-1"]["seconds"] / results["dask-2"]["seconds"]
    out = {
        "machine": machine_facts(),
        "quick": args.quick,
        "runs": results,
        "speedup_1_to_2_workers": speedup,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"[scaling] speedup 1 -> 2 workers: {speedup:.2f}x; {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
