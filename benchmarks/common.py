"""Shared benchmark plumbing: records, timing with warm-up and repeats, machine facts, the JSON
file and the printed table, and the data the suites share (a simulated, ingested trip; small
trained models).

Every record is one figure with the baseline measured beside it in the same run (or none), the
ratio figure / baseline, the spread of the repeats and how many there were (the figure is their
median). Published figures, which are not measured here, go in ``notes["published"]``, never in
``baseline``.
"""

from __future__ import annotations

import atexit
import functools
import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

SCHEMA = 2  # of bench-results/latest.json
RECORD_KEYS = (
    "name",
    "figure",
    "unit",
    "baseline",
    "baseline_name",
    "ratio",
    "spread",
    "runs",
    "notes",
)


@dataclass
class Record:
    name: str  # <suite>.<what>
    figure: float  # the median of `runs` repeats
    unit: str
    baseline: float | None = None  # measured beside the figure, in the same run
    baseline_name: str | None = None
    spread: float | None = None  # (max - min) / median of the figure's repeats, as a fraction
    runs: int = 1
    notes: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        return self.figure / self.baseline if self.baseline else None

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (self.ratio if k == "ratio" else d[k]) for k in RECORD_KEYS}


def timed(fn: Callable[[], object], repeats: int = 3, warmup: int = 1) -> tuple[float, float]:
    """Median seconds of `repeats` calls after `warmup` calls, and the relative spread."""
    times = repeat_times(fn, repeats, warmup)
    return median_spread(times)


def repeat_times(fn: Callable[[], object], repeats: int = 3, warmup: int = 1) -> list[float]:
    """Seconds of each of `repeats` calls, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_spread(times: list[float]) -> tuple[float, float]:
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
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    facts = {
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "cpu": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    try:
        facts["load_average"] = list(os.getloadavg())  # how busy the machine was
    except OSError:
        pass
    for mod in ("numpy", "torch", "open3d", "sklearn", "scipy", "pyarrow", "mcap"):
        try:
            facts[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing module is just not reported
            facts[mod] = None
    try:
        import torch

        facts["torch_threads"] = torch.get_num_threads()
        facts["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except Exception:  # noqa: BLE001
        pass
    return facts


def payload(
    records: list[Record],
    *,
    quick: bool,
    suites: list[str],
    seconds: dict[str, float],
    failed: dict[str, str] | None = None,
) -> dict:
    return {
        "schema": SCHEMA,
        "quick": quick,
        "suites": suites,
        "suite_seconds": seconds,
        "failed": failed or {},
        "machine": machine_facts(),
        "records": [r.to_dict() for r in records],
    }


def write_results(data: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    tmp.replace(path)


def _g(x: float) -> str:
    return f"{x:.3g}"


def format_table(records: list[Record]) -> str:
    head = f"{'benchmark':40} {'figure':>20} {'spread':>7} {'runs':>4}  {'baseline (same run)':<40}"
    lines = [head + f" {'ratio':>9}", "-" * (len(head) + 10)]
    for r in records:
        fig = f"{_g(r.figure)} {r.unit}"
        spread = f"±{100 * r.spread:.0f}%" if r.spread is not None else "-"
        base = f"{r.baseline_name}: {_g(r.baseline)}" if r.baseline is not None else "-"
        ratio = f"{r.ratio:.3g}x" if r.ratio is not None else "-"
        lines.append(f"{r.name:40} {fig:>20} {spread:>7} {r.runs:>4}  {base:<40} {ratio:>9}")
    return "\n".join(lines)


def print_table(records: list[Record]) -> None:
    print(format_table(records))


# ------------------------------------------------------------------------- shared data


def scratch_dir(prefix: str) -> Path:
    """A temporary directory removed when the process exits."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, path, True)
    return path


def ingested_trip(tmp: str | Path, frames_per_recording: int, seed: int):
    """A simulated trip (one recording per cultivar, sites in turn) ingested into a storage
    under `tmp`; returns (trip directory, Storage)."""
    from peduncle.ingest.recordings import IngestOptions, ingest_paths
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

    from peduncle.codecs import decode_png
    from peduncle.datasets import FRAMES

    cols = ["stamp_ns", "depth", "fx", "fy", "cx", "cy"]
    frames = {f["stamp_ns"]: f for f in storage.read(FRAMES, columns=cols).to_pylist()}
    depth = {ns: decode_png(f["depth"], np.uint16, "depth") / 1000.0 for ns, f in frames.items()}
    return frames, depth


# training overrides that keep the benchmark models small (speed does not depend on quality)
SMALL_TRAINING = (
    "miniinception.epochs=1",
    "svm.c_grid=[10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=300",
    "svm.sample_per_class=1500",
)


@dataclass(frozen=True)
class Trained:
    """A simulated, ingested and built trip with small PFH-SVM and MiniInception models."""

    trip: Path
    storage: object  # peduncle.storage.Storage
    cfg: object  # peduncle.config.PipelineConfig
    svm: str  # model refs (name@version)
    cnn: str
    train_seconds: float

    @property
    def models_dir(self) -> Path:
        """The storage's model artefacts (``models/``), a local folder: copied into the fresh
        storage roots of the end-to-end and scaling runs."""
        return Path(self.storage.models_path())


@functools.cache
def trained(quick: bool) -> Trained:
    """Made once per process (fixed seed) and shared by the detect, models and end-to-end
    suites; training is never inside a timing."""
    from peduncle import build as B
    from peduncle import train as T
    from peduncle.config import PipelineConfig
    from peduncle.training_data import TrainRequest

    cfg = PipelineConfig.load(None, list(SMALL_TRAINING))
    trip, storage = ingested_trip(scratch_dir("bench-trained-"), 2 if quick else 5, seed=4321)
    B.build(storage, cfg, fruit_labels=trip / "ground_truth")
    t0 = time.perf_counter()
    request = TrainRequest()  # every cultivar ("all"), every training frame, seed 0
    svm = T.train("pfh-svm", storage, cfg, request).ref
    cnn = T.train("miniinception", storage, cfg, request).ref
    return Trained(trip, storage, cfg, svm, cnn, time.perf_counter() - t0)
