"""Prefect flow: ingest field recordings into the frames dataset.

Thin wiring over ``peduncle.ingest``: one task per recording, mapped over the inputs. A task
retries on I/O errors (a flaky share, an object store hiccup); a recording that is bad in itself
(not MCAP, missing streams, ...) is not retried: it comes back as a failed summary, and the
other recordings go on. Tasks pass paths and small summaries, never images, so the same flow
runs its tasks on Dask workers against shared storage.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path, PurePath
from typing import Any

from prefect import flow, get_run_logger, task, unmapped
from prefect.task_runners import ThreadPoolTaskRunner

from peduncle.config import IngestConfig
from peduncle.ingest import recordings
from peduncle.ingest.annotation_folders import unread_annotations
from peduncle.ingest.plan import check_annotations
from peduncle.names import shown_path, utf8_path
from peduncle.storage import Storage

from .runners import TRANSIENT_RETRIES


@task(**TRANSIENT_RETRIES, task_run_name="ingest {path}")
def ingest_one(
    path: str, storage: str | None, options: dict[str, Any], sha256: str | None = None
) -> dict[str, Any]:
    opts = _options(options)
    return recordings.ingest_safely(path, Storage(storage), opts, sha256=sha256).to_dict()


def _options(options: dict[str, Any]) -> recordings.IngestOptions:
    options = dict(options)
    cfg = IngestConfig(**options.pop("ingest", {}))
    return recordings.IngestOptions(ingest=cfg, **options)


@flow(name="ingest", task_runner=ThreadPoolTaskRunner(max_workers=1))
def ingest_flow(
    paths: list[str],
    storage: str | None = None,
    annotations: str | None = None,
    cultivar: str | None = None,
    site: str | None = None,
    trip: str | None = None,
    strict: bool = False,
    ingest_config: IngestConfig | None = None,
    facts_if_missing: dict[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Ingest every recording under `paths` (files or directories). One task at a time by
    default: each task already encodes on a thread per core. `cultivar`, `site`, `trip`
    override every recording's metadata; `facts_if_missing` fills in what a recording's
    metadata does not name (a ROS 1 bag names nothing)."""
    logger = get_run_logger()
    # a missing folder would leave every frame unlabelled: an error before anything is written
    check_annotations(annotations, "annotations")
    files = [str(p) for p in recordings.expand_paths(paths)]
    options = {
        "ingest": asdict(ingest_config or IngestConfig()),
        "annotations": annotations,
        "cultivar": cultivar,
        "site": site,
        "trip": trip,
        "facts_if_missing": facts_if_missing or {},
        "strict": strict,
    }
    # the same bytes twice: the name they are stored under wins, else one with annotations
    hashes, repeats = recordings.hashes_and_repeats(files, Storage(storage), annotations)
    # a name that is not UTF-8 cannot be a task's parameter: refused here, as the task would
    unnamed = {f for f in files if not utf8_path(f)}
    unique = [f for f in files if f not in repeats and f not in unnamed]
    futures = dict(
        zip(
            unique,
            ingest_one.map(
                unique,
                storage=unmapped(storage),
                options=unmapped(options),
                sha256=[hashes.get(f) for f in unique],
            ),
            strict=True,
        )
    )
    summaries = []
    for path in files:
        if path in repeats:
            summaries.append(
                recordings.duplicate_summary(path, repeats[path], annotations).to_dict()
            )
            continue
        if path in unnamed:
            refused = recordings.ingest_safely(path, Storage(storage), _options(options))
            summaries.append(refused.to_dict())
            continue
        try:
            summaries.append(futures[path].result())
        except Exception as exc:  # noqa: BLE001 - retries spent: report it, keep the others
            summaries.append(
                recordings.IngestSummary(
                    file=path,
                    recording=Path(path).stem,
                    status="failed",
                    error=f"{path}: {type(exc).__name__}: {exc}",
                    errors=1,
                ).to_dict()
            )
    failed = [s for s in summaries if s["status"] == "failed"]
    logger.info(
        "ingested %d recording(s): %d frames, %d failed",
        len(summaries),
        sum(s["frames"] for s in summaries),
        len(failed),
    )
    for s in summaries:
        if s.get("damage"):  # recovered: the readable messages were ingested
            logger.warning("%s: damaged, recovered what was readable: %s", s["file"], s["damage"])
    for s in summaries:
        if s["status"] != "ok":
            logger.warning("%s: %s", s["status"], s["error"])
        if s.get("label_problems"):  # those frames are written without labels
            logger.warning(
                "%s: %d label problem(s), those frames written without labels: %s",
                s["file"],
                s["label_problems"],
                "; ".join(s["label_problem_reasons"]),
            )
        if s.get("annotations_unmatched"):
            logger.warning(
                "%s: %d annotation mask(s) match no frame, e.g. %s",
                s["file"],
                s["annotations_unmatched"],
                ", ".join(s["annotations_unmatched_files"]),
            )
        if s.get("annotations_skipped"):
            logger.warning(
                "%s: %d annotation mask(s) not used: their frames were skipped as damaged "
                "(ingest_errors): %s",
                s["file"],
                s["annotations_skipped"],
                ", ".join(
                    f"{p} (frame {PurePath(p).stem})" for p in s["annotations_skipped_files"]
                ),
            )
        if s.get("labels_dropped"):
            logger.warning(
                "%s: %d labelled frame(s) of the replaced bytes are not in these bytes (or "
                "their colour differs): unlabelled now",
                s["recording"],
                s["labels_dropped"],
            )
        if s.get("labels_removed"):
            logger.warning(
                "%s: %d labelled frame(s) have no mask in the annotation folder: unlabelled now",
                s["recording"],
                s["labels_removed"],
            )
        for note in s.get("notes", []):  # labels kept, earlier bytes replaced
            logger.info("%s: %s", s["recording"], note)
    stems = [recordings.recording_stem(shown_path(f)) for f in files]
    if unread := unread_annotations(annotations, stems):  # one level off, or empty
        logger.warning("%s", unread)
    strays = recordings.stray_annotation_folders(annotations, stems, Storage(storage))
    if strays:
        logger.warning(
            "%d annotation folder(s) match no recording (of this run or stored), their masks "
            "label nothing: %s",
            len(strays),
            ", ".join(shown_path(f) for f in strays),
        )
    return summaries
