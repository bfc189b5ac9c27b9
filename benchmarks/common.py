"""Shared benchmark plumbing: timing with warm-up and repeats, machine facts, JSON output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass
class Record:
    name: str
    figure: float
    unit: str
    baseline: float | None = None
    baseline_name: str | None = None
    spread: float | None = None  # (max - min) / median of the repeats, as a fraction
    runs: int = 1
    notes: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        return self.figure / self.baseline if self.baseline else None

    def to_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio}


def timed(fn: Callable[[], object], repeats: int = 3, warmup: int = 1) -> tuple[float, float]:
    """Median seconds of `repeats` calls after `warmup` calls, and the relative spread."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return med, (max(times) - min(times)) / med if med else 0.0


def machine_facts() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    facts = {"cores": os.cpu_count(), "cpu": cpu, "python": platform.python_version()}
    for mod in ("numpy", "torch", "open3d", "sklearn", "pyarrow", "mcap"):
        try:
            facts[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing module is just not reported
            facts[mod] = None
    return facts


def write_results(records: list[Record], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_facts(), "records": [r.to_dict() for r in records]}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)


def print_table(records: list[Record]) -> None:
    print(f"{'benchmark':34} {'figure':>18} {'baseline (same run)':>34} {'ratio':>8}")
    for r in records:
        base = f"{r.baseline_name}: {r.baseline:.3g}" if r.baseline is not None else "-"
        ratio = f"{r.ratio:.2f}x" if r.ratio is not None else "-"
        spread = f" ±{100 * r.spread:.0f}%" if r.spread is not None else ""
        print(f"{r.name:34} {r.figure:>10.3g} {r.unit:<7}{spread:>5} {base:>34} {ratio:>8}")


def ingested_trip(tmp: str | Path, frames_per_recording: int, seed: int):
    """A simulated trip (one recording per cultivar, sites in turn) ingested into a storage
    under `tmp`; returns (trip directory, Storage)."""
    from peduncle.ingest import IngestOptions, ingest_paths
    from peduncle.sim.trip import TripSpec, write_trip
    from peduncle.storage import Storage

    trip = Path(tmp) / "trip"
    spec = TripSpec(
        cultivars=("ducati", "mercuno"),
        sites=("cleveland", "giru"),
        recordings=1,
        frames_per_recording=frames_per_recording,
        seed=seed,
    )
    write_trip(trip, spec)
    storage = Storage(Path(tmp) / "storage")
    ingest_paths(
        [trip / "recordings"], storage, IngestOptions(annotations=str(trip / "annotations"))
    )
    return trip, storage


def frame_depths(storage) -> tuple[dict, dict]:
    """Frames' intrinsics and decoded depth (metres), both keyed by stamp_ns."""
    import numpy as np

    from peduncle.build import decode_png

    cols = ["stamp_ns", "depth", "fx", "fy", "cx", "cy"]
    frames = {f["stamp_ns"]: f for f in storage.read("frames", columns=cols).to_pylist()}
    depth = {ns: decode_png(f["depth"], np.uint16, "depth") / 1000.0 for ns, f in frames.items()}
    return frames, depth
