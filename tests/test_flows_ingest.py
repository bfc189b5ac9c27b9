"""The ingest flow under Prefect (one test server for the session)."""

import pytest

from peduncle.storage import Storage
from tests.recording import factory as F


@pytest.fixture
def trip(tmp_path):
    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2, seed=1))
    F.write(tmp_path / "in" / "b.mcap", F.make_frames(3, seed=2), F.Spec(family="protobuf"))
    (tmp_path / "in" / "c.mcap").write_bytes(b"not mcap")
    return tmp_path


def test_flow_maps_over_recordings_and_reports_failures(trip, prefect_harness):
    from peduncle_flows.ingest import ingest_flow

    store = str(trip / "st")
    summaries = ingest_flow([str(trip / "in")], storage=store, site="giru")
    by = {s["recording"]: s for s in summaries}
    assert by["a"]["status"] == by["b"]["status"] == "ok"
    assert (by["a"]["frames"], by["b"]["frames"]) == (2, 3)
    assert by["c"]["status"] == "failed" and "not an MCAP file" in by["c"]["error"]
    t = Storage(store).read("frames")
    assert t.num_rows == 5 and set(t.column("site").to_pylist()) == {"giru"}
    # a rerun replaces, never duplicates
    ingest_flow([str(trip / "in")], storage=store, site="giru")
    assert Storage(store).read("frames").num_rows == 5


def test_retry_condition_only_for_io_errors():
    from prefect.states import Completed, Failed

    from peduncle_flows.runners import retry_io

    assert retry_io(None, None, Failed(data=OSError("share gone"))) is True
    assert retry_io(None, None, Failed(data=TimeoutError("slow store"))) is True
    assert retry_io(None, None, Failed(data=ValueError("bad recording"))) is False
    # the input itself is wrong: a retry meets it again
    assert retry_io(None, None, Failed(data=FileNotFoundError("typo'd inbox"))) is False
    assert retry_io(None, None, Failed(data=PermissionError("read-only"))) is False
    assert retry_io(None, None, Completed(data=1)) is False


def test_the_package_never_imports_prefect():
    import subprocess
    import sys

    code = (
        "import sys, peduncle.ingest.recordings, peduncle.ingest.images, peduncle.cli, "
        "peduncle.storage, peduncle.annotations; "
        "sys.exit('prefect' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
