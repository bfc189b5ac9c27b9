"""A tiny storage root with every state `peduncle.catalog` tells apart, built once per session
(tests/test_catalog.py and tests/cli/test_catalog.py share it; neither changes it).

The simulated trip `2026-03-02` (one ducati recording of 3 frames, all in the train split, so
metrics and reports are on the train split: `CFG`), built, and:

- ``colour-only-all``: trained, detected, evaluated, reported: every step done;
- ``pfh-svm-all``: detected, evaluated, reported, then trained again (another seed): its steps
  were made with an older version, so stale;
- ``pfh-svm-all-2f``: trained only: every step missing.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from peduncle import build as B
from peduncle import detect as D
from peduncle import train as T
from peduncle.config import PipelineConfig
from peduncle.evaluation import evaluate
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.report import write_reports
from peduncle.storage import Storage
from peduncle.training_data import TrainRequest

TRIP = "2026-03-02"
SETTINGS = [
    "evaluation.split=train",
    "svm.c_grid=[10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=100",
    "svm.sample_per_class=300",
]
CFG = PipelineConfig.load(None, SETTINGS)


@cache
def stored(sim_trip: Path, root: Path) -> tuple[Storage, dict[str, str]]:
    """The storage root at `root` and each model's name -> its first version."""
    storage = Storage(root)
    ingest_paths(
        [sim_trip / "recordings"], storage, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    B.build(storage, CFG, fruit_labels=sim_trip / "ground_truth")
    first = {}
    for kind in ("colour-only", "pfh-svm"):
        r = T.train(kind, storage, CFG)
        first[r.name] = r.version
        D.detect(storage, r.name, CFG)
    evaluate(storage, CFG)
    write_reports(storage, CFG, TRIP)
    T.train("pfh-svm", storage, CFG, TrainRequest(seed=1))  # a new LATEST
    r = T.train("pfh-svm", storage, CFG, TrainRequest(train_frames=2))
    first[r.name] = r.version
    return storage, first
