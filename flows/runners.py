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

RUNNERS = ("local", "dask")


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
