"""Simulator speed: seconds per frame (with ground truth and annotation) on one core and on all."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from .common import Record

_CHILD = """
import json, sys, time
from peduncle.sim.generate import simulate_recording
frames = int(sys.argv[1])
list(simulate_recording(99, "ducati", "cleveland", 0, 1))  # warm-up: imports, first scene
times = []
for r in range(3):
    t0 = time.perf_counter()
    for _ in simulate_recording(100 + r, "mercuno" if r % 2 else "ducati", "giru" if r % 2 else "cleveland", r, frames):
        pass
    times.append((time.perf_counter() - t0) / frames)
print(json.dumps(times))
"""


def _run(frames: int, one_core: bool) -> list[float]:
    pre = (lambda: os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})) if one_core else None
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(frames)],
        check=True,
        capture_output=True,
        text=True,
        preexec_fn=pre,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> list[Record]:
    frames = 2 if quick else 8
    records = []
    per_core = {}
    for one_core in (True, False):
        times = sorted(_run(frames, one_core))
        med = times[len(times) // 2]
        per_core[one_core] = med
        records.append(
            Record(
                name=f"simulator.frame_{'1core' if one_core else 'allcores'}",
                figure=med,
                unit="s/frame",
                spread=(times[-1] - times[0]) / med,
                runs=len(times),
                notes={
                    "frames_per_run": frames,
                    "target_s_per_frame_1core": 0.5,
                    "frames_per_s": 1 / med,
                },
            )
        )
    records[1].baseline, records[1].baseline_name = per_core[True], "1 core s/frame"
    return records
