"""Task runners for the flows: the local default or Dask.

``local``: each flow's own runner (threads; heavy steps one task at a time, since each already
uses every core). ``dask``: a Dask cluster, either a scheduler at ``dask_address``
(``tcp://host:8786``) or a ``LocalCluster`` of ``dask_workers`` single-threaded worker processes
started for the run; every subflow's tasks (per recording ingest, build and detect, per model
training) then run on its workers. Tasks exchange paths and keys only, so a worker needs the same
storage root (a shared path or an object-store URL) and nothing else.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from peduncle.storage import DATASETS, Storage

RUNNERS = ("local", "dask")
# errors of the inputs themselves: a retry meets them again
_PERMANENT_OS_ERRORS = (
    FileNotFoundError,
    FileExistsError,
    PermissionError,
    IsADirectoryError,
    NotADirectoryError,
)


def retry_io(task, task_run, state) -> bool:  # noqa: ANN001 - Prefect's callback signature
    """Retry only what a retry can fix: transient I/O errors (a flaky share, an object store
    hiccup, a timeout), not a bad input, a missing file or a bug."""
    try:
        state.result()
    except _PERMANENT_OS_ERRORS:
        return False
    except OSError:
        return True
    except Exception:  # noqa: BLE001
        return False
    return False


# the retry policy of every task
TRANSIENT_RETRIES = {"retries": 2, "retry_delay_seconds": 5, "retry_condition_fn": retry_io}


@contextmanager
def dask_cluster(runner: str, address: str | None, workers: int) -> Iterator[str | None]:
    """The scheduler address to hand the subflows (None: the local runner)."""
    if runner not in RUNNERS:
        raise ValueError(f"unknown task runner {runner!r} (known: {', '.join(RUNNERS)})")
    if runner == "local":
        yield None
    elif address:
        yield address
    else:
        from distributed import LocalCluster

        with LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster:
            yield cluster.scheduler_address


def on(subflow, address: str | None):  # noqa: ANN001, ANN201 - a Prefect Flow in and out
    """`subflow` as is, or with its tasks sent to the Dask scheduler at `address`."""
    if address is None:
        return subflow
    from prefect_dask import DaskTaskRunner

    return subflow.with_options(task_runner=DaskTaskRunner(address=address))


RUN_LOCK = "runs"  # <root>/datasets/.locks/runs.lock: held by the flow run writing the root
RUN_WAIT_S = 6 * 3600.0  # a run waits this long for the one before it, then fails (LockError)


@contextmanager
def storage_slot(storage: str | None, logger) -> Iterator[None]:  # noqa: ANN001 - a run logger
    """Hold the storage root's run lock for the whole run, so two runs on one root (two
    schedules, a schedule and a run from the command line) take turns instead of interleaving
    their steps; the datasets' own locks already keep each commit whole. The lock is the
    storage's (`Storage.lock`: an ``flock`` on local roots, a lock object on S3), so a run that
    dies (SIGKILL, power loss) frees it at once (local) or when its lease runs out (S3); the
    deployments also run one flow run at a time each (`serve.py`)."""
    root = Storage(storage)
    root.lock_wait_s = RUN_WAIT_S
    waiting = lambda: logger.info("storage %s is in use by another run: waiting", root.root)  # noqa: E731
    with root.lock(DATASETS, RUN_LOCK, on_wait=waiting):
        yield
