"""Shared fixtures. Prefect's environment is set here, before anything imports prefect."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

_PREFECT_HOME = tempfile.mkdtemp(prefix="peduncle-prefect-")
os.environ.setdefault("PREFECT_HOME", _PREFECT_HOME)
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
# the CLI tests' ephemeral servers: a loaded 2-core machine has taken over 90 s to start one
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "300")
os.environ.setdefault("PREFECT_LOGGING_TO_API_ENABLED", "false")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# property tests draw the same examples on every run (a CI gate must be reproducible);
# HYPOTHESIS_PROFILE=explore searches afresh each time
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# ------------------------------------------------------------------------- the order of files

# The files that take longest (about 400 s down to 50 s each on 2 busy cores, 2026-12-18), first:
# with `--dist loadfile` a file is one process's work, and the scheduler's own order (files with
# the most tests first) left these few-test files to the end, one process busy minutes after the
# other had finished. The Makefile passes --no-loadscope-reorder so that this order holds.
LONGEST_FIRST = (
    "tests/reliability/test_flow_crashes.py",
    "tests/test_flows_field_trip.py",
    "tests/test_train.py",
    "tests/models/test_miniinception.py",
    "tests/report/test_colour_only.py",
    "tests/test_storage_s3.py",
    "tests/reliability/test_crashes.py",
    "tests/test_detect.py",
    "tests/report/test_index.py",
    "tests/test_study.py",
    "tests/reliability/test_identity.py",
    "tests/sim/test_hardness.py",
    "tests/cli/test_catalog.py",
    "tests/test_evaluation.py",
)


def pytest_collection_modifyitems(items):
    rank = {f: i for i, f in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


# ---------------------------------------------------------------- the reliability suite's counts


def pytest_sessionfinish(session):
    out = getattr(session.config, "workeroutput", None)
    if out is not None:  # a pytest-xdist worker: hand its counts to the controller
        from tests.reliability import counts

        out["reliability_counts"] = json.dumps(counts.export())


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # noqa: ARG001 - pytest-xdist's controller
    data = getattr(node, "workeroutput", {}).get("reliability_counts")
    if data:
        from tests.reliability import counts

        counts.merge(json.loads(data))


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    from tests.reliability import counts

    if not counts.COUNTS["kinds"] or hasattr(config, "workerinput"):
        return
    report = counts.report()
    target = os.environ.get("PEDUNCLE_RELIABILITY_COUNTS") or str(
        Path(str(config._tmp_path_factory.getbasetemp())) / "reliability-counts.json"
    )
    Path(target).write_text(json.dumps(report, indent=2))
    terminalreporter.write_line(
        f"reliability: {report['damage_kinds']} damage kinds, {report['files_generated']} files, "
        f"{report['crashes']} crashes, {report['silent_data_loss']} silent data loss "
        f"({report['outcomes']}) -> {target}"
    )


@pytest.fixture(scope="session")
def prefect_harness():
    """One Prefect test server for the whole session; only the flow tests ask for it."""
    from prefect.testing.utilities import prefect_test_harness

    # a loaded 2-core machine has taken over 90 s to start it (migrations, uvicorn)
    with prefect_test_harness(server_startup_timeout=300):
        yield


@pytest.fixture(scope="session")
def sim_trip(tmp_path_factory):
    """A tiny simulated field trip: one ducati recording of 3 frames, with annotations."""
    from peduncle.sim.trip import TripSpec, write_trip

    out = tmp_path_factory.mktemp("sim-trip")
    write_trip(
        out,
        TripSpec(
            cultivars=("ducati",),
            sites=("cleveland",),
            recordings=1,
            frames_per_recording=3,
            seed=3,
        ),
    )
    return out


S3_ENV = {  # how a user points pyarrow and s3fs at an S3 endpoint (docs/storage.md)
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
}


@pytest.fixture(scope="session")
def s3_server():
    """A real S3 endpoint on localhost (moto's server mode) for the session: its URL. Skipped
    when moto's server or s3fs is not installed (the `test` and `s3` extras)."""
    try:
        import s3fs  # noqa: F401 - the locks of an S3 root use it
        from moto.server import ThreadedMotoServer
    except ImportError as exc:
        pytest.skip(f"S3 tests need moto[server] and s3fs (pip install -e '.[test,s3]'): {exc}")
    import logging

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # not a line per request
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    try:
        yield f"http://{host}:{port}"
    finally:
        server.stop()


@pytest.fixture
def s3_root(s3_server, monkeypatch):
    """A fresh bucket on `s3_server` and this process's environment pointed at it: the storage
    root ``s3://<bucket>/peduncle``. The environment is in ``s3_root.env`` for subprocesses."""
    import uuid

    import boto3

    env = {**S3_ENV, "AWS_ENDPOINT_URL": s3_server}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    for k in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "PEDUNCLE_STORAGE"):
        monkeypatch.delenv(k, raising=False)
    bucket = f"peduncle-{uuid.uuid4().hex[:12]}"
    boto3.client("s3", endpoint_url=s3_server).create_bucket(Bucket=bucket)
    return S3Root(f"s3://{bucket}/peduncle", bucket, env)


class S3Root(str):
    """A storage root URL with its bucket and the environment that reaches it."""

    def __new__(cls, url: str, bucket: str, env: dict[str, str]):
        self = super().__new__(cls, url)
        self.bucket, self.env = bucket, env
        return self
