"""Prefect flow: batch detection with one trained model (thin wiring over ``peduncle.detect``).

Plan (resolve the model, find recordings whose detections are missing or stale), then one task
per recording. Tasks pass the small plan and part keys, never scores or points.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from prefect import flow, get_run_logger, task, unmapped
from prefect.task_runners import ThreadPoolTaskRunner

from peduncle import detect as D
from peduncle.config import PipelineConfig
from peduncle.storage import Storage

from .runners import TRANSIENT_RETRIES


@task(name="plan detection", **TRANSIENT_RETRIES)
def plan(
    storage: str | None, model: str, config: dict[str, Any], cultivar: str | None, trip: str | None
) -> D.DetectPlan:
    return D.plan_detect(
        Storage(storage), model, PipelineConfig.from_dict(config), cultivar=cultivar, trip=trip
    )


@task(**TRANSIENT_RETRIES, task_run_name="detect {part[recording]}")
def detect_one(
    storage: str | None, config: dict[str, Any], the_plan: D.DetectPlan, part: dict
) -> dict:
    return asdict(D.detect_part(Storage(storage), PipelineConfig.from_dict(config), the_plan, part))


@flow(name="detect", task_runner=ThreadPoolTaskRunner(max_workers=1))
def detect_flow(
    model: str,
    storage: str | None = None,
    cultivar: str | None = None,
    trip: str | None = None,
    config: PipelineConfig | None = None,
) -> dict[str, Any]:
    """Detect with `model` (NAME or NAME@VERSION) on every recording not yet done (or changed).
    One task at a time by default: scoring already uses both cores."""
    logger = get_run_logger()
    cfg = (config or PipelineConfig()).to_dict()
    the_plan = plan(storage, model, cfg, cultivar, trip)
    for warning in the_plan.warnings:
        logger.warning("%s", warning)
    parts = [
        f.result()
        for f in detect_one.map(unmapped(storage), unmapped(cfg), unmapped(the_plan), the_plan.todo)
    ]
    totals = {
        k: sum(p[k] for p in parts)
        for k in ("rois", "points", "poses", "score_seconds", "filter_seconds")
    }
    errors = [e for p in parts for e in p["errors"]]
    logger.info(
        "detected with %s: %d recording(s) (%d up to date), %s, %d errors",
        the_plan.model,
        len(parts),
        the_plan.up_to_date,
        totals,
        len(errors),
    )
    return {
        "model": the_plan.model,
        "parts_built": len(parts),
        "parts_up_to_date": the_plan.up_to_date,
        "errors": errors,
        "warnings": the_plan.warnings,
        **totals,
    }
