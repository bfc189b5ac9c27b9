"""The train flow under Prefect gives the same artefacts as the plain functions."""

from pathlib import Path

import numpy as np
import torch

from peduncle import build as B
from peduncle import detectors
from peduncle import train as T
from peduncle.config import PipelineConfig
from peduncle.detectors.miniinception import WEIGHTS_FILE
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.models.svm import SvmModel
from peduncle.storage import Storage

FAST = [
    "miniinception.working_size=32",
    "miniinception.epochs=1",
    "miniinception.batch_size=2",
    "svm.c_grid=[1.0, 10.0]",
    "svm.gamma_grid=[0.1]",
    "svm.cv_sample_per_class=60",
    "svm.sample_per_class=200",
]


def test_train_flow_matches_plain_training(sim_trip, tmp_path, prefect_harness):
    from peduncle_flows.train import train_flow

    cfg = PipelineConfig.load(None, FAST)
    stores = []
    for name in ("flow", "plain"):
        s = Storage(tmp_path / name)
        ingest_paths(
            [sim_trip / "recordings"], s, IngestOptions(annotations=str(sim_trip / "annotations"))
        )
        B.build(s, fruit_labels=sim_trip / "ground_truth")
        stores.append(s)
    result = train_flow(storage=str(stores[0].root), config=cfg.to_dict())
    assert set(result) == {"miniinception", "pfh-svm"}
    plain = {kind: T.train(kind, stores[1], cfg) for kind in ("miniinception", "pfh-svm")}
    for kind, r in result.items():
        assert r["version"] == plain[kind].version and r["ref"] == plain[kind].ref
    a, b = (Path(detectors.resolve_ref(s, result["miniinception"]["ref"])) for s in stores)
    wa, wb = (torch.load(p / WEIGHTS_FILE, weights_only=True) for p in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)  # deterministic: the same weights
    sa, sb = (
        SvmModel.load(Path(detectors.resolve_ref(s, result["pfh-svm"]["ref"]))) for s in stores
    )
    assert np.array_equal(sa.support_vectors, sb.support_vectors)
    # in parallel, one thread each: both models still train and are stored
    par = train_flow(storage=str(stores[0].root), config=cfg.to_dict(), parallel=True, seed=1)
    for r in par.values():
        assert Path(detectors.resolve_ref(stores[0], r["ref"])).is_dir()
