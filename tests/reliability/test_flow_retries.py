"""The ingest flow's retries: a transient I/O error in a task is retried and the run succeeds."""

from __future__ import annotations

from peduncle.ingest import recordings
from peduncle.storage import Storage
from tests.recording import factory as F


def test_transient_oserror_is_retried_and_the_run_succeeds(tmp_path, monkeypatch, prefect_harness):
    import peduncle_flows.ingest as flow_module

    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2, seed=1))
    F.write(tmp_path / "in" / "b.mcap", F.make_frames(3, seed=2))
    calls: dict[str, int] = {}
    real = recordings.ingest_safely

    def flaky(path, storage, opts, progress=None, sha256=None):
        name = str(path).rsplit("/", 1)[-1]
        calls[name] = calls.get(name, 0) + 1
        if name == "a.mcap" and calls[name] == 1:
            raise OSError("transient: the share went away")
        return real(path, storage, opts, progress, sha256)

    monkeypatch.setattr(recordings, "ingest_safely", flaky)
    # the flow's own task, its retries and retry condition kept; only the delay shortened
    monkeypatch.setattr(
        flow_module, "ingest_one", flow_module.ingest_one.with_options(retry_delay_seconds=0)
    )
    store = str(tmp_path / "st")
    summaries = flow_module.ingest_flow([str(tmp_path / "in")], storage=store)
    assert calls == {"a.mcap": 2, "b.mcap": 1}  # retried once, the other untouched
    assert [s["status"] for s in summaries] == ["ok", "ok"]
    assert Storage(store).read("frames").num_rows == 5


def test_a_persistent_oserror_fails_that_recording_only(tmp_path, monkeypatch, prefect_harness):
    import peduncle_flows.ingest as flow_module

    F.write(tmp_path / "in" / "a.mcap", F.make_frames(2, seed=1))
    F.write(tmp_path / "in" / "b.mcap", F.make_frames(3, seed=2))
    calls: dict[str, int] = {}
    real = recordings.ingest_safely

    def broken(path, storage, opts, progress=None, sha256=None):
        name = str(path).rsplit("/", 1)[-1]
        calls[name] = calls.get(name, 0) + 1
        if name == "a.mcap":
            raise OSError("disk gone for good")
        return real(path, storage, opts, progress, sha256)

    monkeypatch.setattr(recordings, "ingest_safely", broken)
    monkeypatch.setattr(
        flow_module, "ingest_one", flow_module.ingest_one.with_options(retry_delay_seconds=0)
    )
    summaries = flow_module.ingest_flow([str(tmp_path / "in")], storage=str(tmp_path / "st"))
    assert calls["a.mcap"] == 3  # the first try and two retries
    by = {s["recording"]: s for s in summaries}
    assert by["a"]["status"] == "failed" and "disk gone" in by["a"]["error"]
    assert by["b"]["status"] == "ok"
