"""Storage by URL: datasets on an fsspec filesystem (here fsspec's in-memory one, standing in for
an object store) read and write through pyarrow, with the same rows as on a local path."""

import hashlib
import json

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


def _selector(s: Storage):
    import pyarrow.fs as pafs

    return pafs.FileSelector(s.base, recursive=True)
