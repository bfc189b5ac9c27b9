"""Serve the deployments: `field-trip/nightly` on a cron schedule, `reprocess-cultivar/on-demand`
to trigger with parameters. Each deployment runs one flow run at a time, and every run holds
its storage root's global concurrency limit (`runners.storage_slot`), so two runs never write
one root at once. Needs a Prefect server (`prefect server start`) and
PREFECT_API_URL pointing at it; see the README.

    python -m peduncle_flows.serve --inbox /data/inbox --storage /data/peduncle --cron "0 2 * * *"
"""

from __future__ import annotations

import argparse

from prefect import serve

from .field_trip import field_trip_flow, reprocess_cultivar_flow


def deployments(inbox: str, storage: str | None, cron: str, timezone: str) -> list:
    nightly = field_trip_flow.to_deployment(
        name="nightly",
        schedule={"cron": cron, "timezone": timezone},
        parameters={"inbox": inbox, "storage": storage},
        concurrency_limit=1,  # a run that falls due while one is running waits for it
        description="Process the inbox's trip folders (new recordings, annotations that "
        "arrived since): ingest, build, train if needed, detect, evaluate, report.",
        tags=["peduncle"],
    )
    on_demand = reprocess_cultivar_flow.to_deployment(
        name="on-demand",
        parameters={"storage": storage},
        concurrency_limit=1,
        description="Reprocess one cultivar (parameter cultivar; retrain: true to retrain).",
        tags=["peduncle"],
    )
    return [nightly, on_demand]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m peduncle_flows.serve", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--inbox",
        required=True,
        help="where field trips are uploaded: a folder of trip folders (<inbox>/<trip>/...)",
    )
    p.add_argument("--storage", help="storage root (default $PEDUNCLE_STORAGE, else storage/)")
    p.add_argument(
        "--cron", default="0 2 * * *", help="field-trip schedule (default nightly 02:00)"
    )
    p.add_argument("--timezone", default="UTC")
    args = p.parse_args(argv)
    serve(*deployments(args.inbox, args.storage, args.cron, args.timezone))


if __name__ == "__main__":
    main()
