"""Prefect flow: train detectors (default: the study's two, MiniInception and PFH-SVM) from the
rois/points datasets.

Thin wiring over ``peduncle.train``: one task per detector kind, each reading the datasets and
writing its versioned artefact itself; tasks pass the storage root, the config as a dict and small
result dicts, never images or points. The two tasks may run in parallel (``parallel=True``): then
each gets one of this machine's two cores (torch and scikit-learn threads set to 1), else they
run one after the other with two threads each.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.task_runners import ThreadPoolTaskRunner

from peduncle import detectors
from peduncle import train as T
from peduncle.config import PipelineConfig
from peduncle.storage import Storage
from peduncle.training_data import TrainProgress, TrainRequest

from .runners import TRANSIENT_RETRIES


class LoggedProgress(TrainProgress):
    """Training progress as the run's log lines: one per epoch or stage."""

    def __init__(self, kind: str) -> None:
        self.kind, self.logger = kind, get_run_logger()

    def stage(self, text: str) -> None:
        self.logger.info("%s: %s", self.kind, text)

    def epoch(self, log) -> None:  # noqa: ANN001 - engine.EpochLog
        f1 = log.validation.get("f1")
        self.logger.info(
            "%s epoch %d: loss %.4f, validation F1 %s, %.1f s",
            self.kind,
            log.epoch + 1,
            log.train_loss,
            "-" if f1 is None else f"{f1:.3f}",
            log.seconds,
        )


@task(**TRANSIENT_RETRIES, task_run_name="train {kind}")
def train_one(
    kind: str,
    storage: str | None,
    config: dict[str, Any],
    cultivar: str,
    train_frames: int | None,
    epochs: int | None,
    seed: int,
) -> dict[str, Any]:
    result = T.train(
        kind,
        Storage(storage),
        PipelineConfig.from_dict(config),
        TrainRequest(cultivar, train_frames, epochs, seed),
        LoggedProgress(kind),
    )
    for w in result.warnings:
        get_run_logger().warning("%s: %s", kind, w)
    return {**asdict(result), "ref": result.ref}


def _threads(cfg: PipelineConfig, n: int) -> PipelineConfig:
    return replace(
        cfg,
        miniinception=replace(cfg.miniinception, threads=n),
        svm=replace(cfg.svm, threads=n),
    )


@flow(name="train", task_runner=ThreadPoolTaskRunner(max_workers=2))
def train_flow(
    storage: str | None = None,
    cultivar: str = "all",
    train_frames: int | None = None,
    epochs: int | None = None,
    seed: int = 0,
    models: list[str] | None = None,
    parallel: bool = False,
    config: PipelineConfig | None = None,
    share_cores: bool = True,
) -> dict[str, dict[str, Any]]:
    """Train `models` (detector kinds; default the registry's defaults) for `cultivar`; returns
    each model's result by kind."""
    logger = get_run_logger()
    kinds = [detectors.get(k).kind for k in models or detectors.default_kinds()]
    cfg = config or PipelineConfig()
    args = (cultivar, train_frames, epochs, seed)
    results: dict[str, dict[str, Any]] = {}
    if parallel:
        # in one process the models share the cores (one thread each); on separate workers
        # (Dask) each keeps the configured threads, so it trains exactly as it would alone
        each = (_threads(cfg, 1) if share_cores else cfg).to_dict()
        futures = {k: train_one.submit(k, storage, each, *args) for k in kinds}
        results = {k: f.result() for k, f in futures.items()}
    else:
        for k in kinds:
            results[k] = train_one(k, storage, cfg.to_dict(), *args)
    for k, r in results.items():
        logger.info(
            "%s: %s, validation F1 %s, %.1f s", k, r["ref"], r["validation"].get("f1"), r["seconds"]
        )
    return results
