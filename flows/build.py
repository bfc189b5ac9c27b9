"""Prefect flow: build the rois and points datasets from the frames dataset.

Thin wiring over ``peduncle.build``: plan (splits, pepper model, what needs building), then one
task per recording's frames part, then removal of parts whose frames are gone. Tasks pass the
small plan and part keys, never images or points.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from prefect import flow, get_run_logger, task, unmapped
from prefect.task_runners import ThreadPoolTaskRunner

from peduncle import build as B
from peduncle.config import PipelineConfig
from peduncle.storage import Storage

from .runners import TRANSIENT_RETRIES


@task(name="plan build", **TRANSIENT_RETRIES)
def plan(storage: str | None, config: dict[str, Any], options: dict[str, Any]) -> B.BuildPlan:
    return B.plan_build(Storage(storage), PipelineConfig.from_dict(config), **options)


@task(**TRANSIENT_RETRIES, task_run_name="build {part[recording]}")
def build_one(
    storage: str | None, config: dict[str, Any], the_plan: B.BuildPlan, part: dict
) -> dict:
    return asdict(B.build_part(Storage(storage), PipelineConfig.from_dict(config), the_plan, part))


@task(name="remove stale parts", **TRANSIENT_RETRIES)
def cleanup(storage: str | None, the_plan: B.BuildPlan) -> int:
    return B.remove_stale(Storage(storage), the_plan)


@flow(name="build", task_runner=ThreadPoolTaskRunner(max_workers=1))
def build_flow(
    storage: str | None = None,
    cultivar: str | None = None,
    trip: str | None = None,
    fruit_labels: str | None = None,
    with_features: bool = True,
    split: str | None = None,
    config: PipelineConfig | None = None,
) -> dict[str, Any]:
    """Build every recording not built yet (or changed). One task at a time by default: Open3D's
    feature computation already uses every core."""
    logger = get_run_logger()
    cfg = (config or PipelineConfig()).to_dict()
    options = {
        "cultivar": cultivar,
        "trip": trip,
        "fruit_labels": fruit_labels,
        "with_features": with_features,
        "forced_split": split,
    }
    the_plan = plan(storage, cfg, options)
    for warning in B.plan_warnings(Storage(storage), the_plan, split):
        logger.warning(warning)
    parts = [
        f.result()
        for f in build_one.map(unmapped(storage), unmapped(cfg), unmapped(the_plan), the_plan.todo)
    ]
    removed = cleanup(storage, the_plan)
    totals = {k: sum(p[k] for p in parts) for k in ("frames", "rois", "rois_with_points", "points")}
    errors = [e for p in parts for e in p["errors"]]
    logger.info(
        "built %d recording(s) (%d up to date): %s, %d frame errors, %d stale parts removed",
        len(parts),
        the_plan.up_to_date,
        totals,
        len(errors),
        removed,
    )
    return {
        "pepper_model": the_plan.pepper_model,
        "parts_built": len(parts),
        "parts_up_to_date": the_plan.up_to_date,
        "parts_deleted": removed,
        "errors": errors,
        **totals,
    }
