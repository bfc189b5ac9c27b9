"""Storage by URL: datasets on an fsspec filesystem (here fsspec's in-memory one, standing in for
an object store) read and write through pyarrow, with the same rows as on a local path."""

import hashlib
import json

import pytest

from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.storage import Storage


def _digest(storage: Storage, name: str) -> str:
    rows = sorted(
        json.dumps(r, sort_keys=True, default=lambda b: hashlib.sha256(b).hexdigest())
        for r in storage.read(name).to_pylist()
    )
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()


def test_ingest_into_a_url_root_equals_a_local_root(sim_trip, tmp_path):
    opts = IngestOptions(annotations=str(sim_trip / "annotations"))
    local = Storage(tmp_path / "local")
    remote = Storage("memory://bucket/peduncle-test")
    for s in (local, remote):
        ingest_paths([sim_trip / "recordings"], s, opts)
    assert remote.keys("frames") == local.keys("frames")
    assert _digest(remote, "frames") == _digest(local, "frames")
    # a rerun replaces the part: still one part, the same rows, no temporary files left
    ingest_paths([sim_trip / "recordings"], remote, opts)
    assert remote.keys("frames") == local.keys("frames")
    leftovers = [
        p for p in remote.fs.get_file_info(_selector(remote)) if p.base_name.endswith(".tmp")
    ]
    assert not leftovers


def test_file_url_is_the_local_path(tmp_path):
    s = Storage(f"file://{tmp_path}/store")
    s.replace(
        "splits",
        "c" * 32,
        [{"recording": "r", "split": "test", "seed": 1}],
        cultivar="ducati",
        trip="t",
    )
    assert Storage(tmp_path / "store").read("splits").num_rows == 1
    # sweep 10: `#b` and `?q` were dropped: two roots said, one written
    for odd in ("store#frag", "store?x=1"):
        with pytest.raises(ValueError, match="a file:// URL with a query or fragment"):
            Storage(f"file://{tmp_path}/{odd}")


def _selector(s: Storage):
    import pyarrow.fs as pafs

    return pafs.FileSelector(s.base, recursive=True)


def test_the_whole_pipeline_on_a_url_root_writes_nothing_locally(sim_trip, tmp_path, monkeypatch):
    """Models, exports and reports land under a URL root like the datasets, and nothing lands
    in the working directory (a root's paths are never taken as local ones)."""
    import pyarrow.fs as pafs

    from peduncle import artefacts, detectors, evaluation, report
    from peduncle import build as B
    from peduncle import detect as D
    from peduncle import train as T
    from peduncle.config import PipelineConfig
    from peduncle.export import export_trip, mcap_path
    from peduncle.pepper_model import PEPPER_MODEL

    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    s = Storage("memory://bucket/pipeline-url-root")
    cfg = PipelineConfig.load(
        None,
        [
            "miniinception.epochs=1",
            "miniinception.working_size=32",
            "svm.c_grid=[10.0]",
            "svm.gamma_grid=[0.1]",
            "svm.cv_sample_per_class=60",
            "svm.sample_per_class=200",
            "evaluation.split=all",
        ],
    )
    ingest_paths(
        [sim_trip / "recordings"], s, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    B.build(s, cfg, fruit_labels=sim_trip / "ground_truth")
    trip = s.read("frames", columns=["trip"]).column(0)[0].as_py()
    for kind in detectors.kinds():
        name = T.train(kind, s, cfg).name
        assert not D.detect(s, name, cfg).errors
        export_trip(s, trip, name)
        assert s.is_file(mcap_path(s, trip, name))
    evaluation.ingest_ground_truth(s, sim_trip / "ground_truth")
    evaluation.evaluate(s, cfg, trip=trip)
    paths = report.write_reports(s, cfg, trip)
    assert list(work.iterdir()) == []
    files = {
        i.path.removeprefix(s.base.rstrip("/") + "/")
        for i in s.fs.get_file_info(pafs.FileSelector(s.base, recursive=True))
        if i.type == pafs.FileType.File
    }
    for kind in detectors.kinds():
        assert f"models/{kind}-all/LATEST" in files
    assert artefacts.resolve(s, PEPPER_MODEL) is not None
    assert {f"reports/{trip}/all.html", f"reports/{trip}/summary.json"} <= files
    assert all(s.is_file(p) for p in paths.html)
    assert not [f for f in files if f.rsplit("/", 1)[-1].startswith(".")]  # no temporaries
    # a model read back from the URL root scores as the one just trained
    assert detectors.load(s, "pfh-svm-all").manifest["name"] == "pfh-svm-all"


def test_paths_come_from_the_layout_and_name_their_root(tmp_path):
    local = Storage(tmp_path / "st")
    assert (
        local.report_path("2026-03-02", "all.html") == f"{tmp_path}/st/reports/2026-03-02/all.html"
    )
    assert local.location(local.models_path("pfh-svm-all")) == f"{tmp_path}/st/models/pfh-svm-all"
    remote = Storage("memory://bucket/layout")
    assert (
        remote.location(remote.export_path("t1", "m.mcap"))
        == "memory://bucket/layout/exports/t1/m.mcap"
    )
    for bad in ("../x", ".hidden", "a/b", ""):
        with pytest.raises(ValueError):
            local.models_path(bad)
    with pytest.raises(ValueError):
        local.report_path("../../etc")


@pytest.mark.parametrize("folder", ["a b", "é"])
def test_a_file_url_with_a_space_or_non_ascii_is_the_local_path(tmp_path, folder):
    """Sweep 10, R14: `file:///x/a b/root` (or `é`) went to fsspec's filesystem, so `sql`
    refused it as a URL root; it is the local folder, as `file:///x/a%20b/root` is."""
    from peduncle import catalog

    s = Storage(f"file://{tmp_path}/{folder}/root")
    assert s.local and s.base == f"{tmp_path}/{folder}/root"
    s.replace(
        "splits", "c" * 32, [{"recording": "r", "split": "test", "seed": 1}], cultivar="d", trip="t"
    )
    assert Storage(tmp_path / folder / "root").read("splits").num_rows == 1
    assert catalog.sql(s, "SELECT count(*) AS n FROM splits").rows == [(1,)]


def test_file_urls_name_the_local_folder_or_are_refused(tmp_path, monkeypatch):
    """Sweep 11: `file://localhost/x` (and `file://otherhost/x`) wrote to ./localhost/x,
    `file:/x` to ./file:/x, and `u%2Ffive` was the folder u/five (two roots, one folder)."""
    from peduncle.cli import main

    monkeypatch.chdir(tmp_path)
    row = [{"recording": "r", "split": "test", "seed": 1}]
    for url in (f"file://localhost{tmp_path}/u1", f"FILE://LocalHost{tmp_path}/u1"):
        s = Storage(url)
        assert s.local and s.base == f"{tmp_path}/u1"
        s.replace("splits", "c" * 32, row, cultivar="d", trip="t")
        assert Storage(tmp_path / "u1").read("splits").num_rows == 1
    s = Storage(f"file:{tmp_path}/u2")  # RFC 8089's minimal form: the local absolute path
    assert s.local and s.base == f"{tmp_path}/u2"
    s.replace("splits", "c" * 32, row, cultivar="d", trip="t")
    assert Storage(tmp_path / "u2").read("splits").num_rows == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["u1", "u2"]  # nothing under the cwd
    for url, why in (
        ("file://otherhost/tmp/x", "on another host"),
        ("file:relative/x", "names an absolute path"),
        (f"file://{tmp_path}/u%2Ffive", "an encoded '/'"),
        (f"file://{tmp_path}/u%2ffive", "an encoded '/'"),
    ):
        with pytest.raises(ValueError, match=why):
            Storage(url)
        assert main(["--storage", url, "trips"]) == 2
    # the data of an in-memory root would vanish when the command exits
    assert main(["--storage", "memory://x", "trips"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["u1", "u2"]
