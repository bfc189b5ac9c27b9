"""Damage on disk after the fact: Parquet parts and model artefacts; unsafe inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from peduncle import artefacts, detectors
from peduncle.config import PipelineConfig
from peduncle.detectors.common import CONFIG_FILE, ModelLoadError
from peduncle.detectors.miniinception import WEIGHTS_FILE
from peduncle.ingest.recordings import IngestOptions, ingest_recording
from peduncle.recording.reader import RecordingError
from peduncle.storage import DatasetError, Storage, check_partition_value
from tests.recording import factory as F

from . import damage as DM
from .counts import record
from .helpers import expect_clear, leftovers


def _part(store: Path) -> Path:
    return next((store / "datasets" / "frames").rglob("*.parquet"))


DAMAGES = {
    "parquet-truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "parquet-garbage": lambda p: p.write_bytes(b"PAR1" + bytes(range(256)) * 8 + b"PAR1"),
    "parquet-empty-file": lambda p: p.write_bytes(b""),
    "parquet-flipped-bytes-in-a-page": lambda p: DM.flipped(
        p, p, list(range(p.stat().st_size // 3, p.stat().st_size // 3 + 4))
    ),
    "parquet-foreign-schema": lambda p: pq.write_table(pa.table({"x": [1, 2]}), p),
    "parquet-wrong-column-type": lambda p: pq.write_table(
        pq.read_table(p).set_column(0, "site", pa.array([1] * pq.read_table(p).num_rows)), p
    ),
}


@pytest.mark.parametrize("kind", sorted(DAMAGES))
def test_damaged_parquet_is_reported_with_its_file(kind, fresh, tmp_path, capsys):
    store = fresh()
    part = _part(store)
    DAMAGES[kind](part)
    storage = Storage(str(store))
    expect_clear(kind, DatasetError, lambda: storage.read("frames"), str(part))
    if kind == "parquet-truncated":  # a later step (build, by its command line) says so
        from peduncle.cli import main

        rc = main(["build", "--storage", str(store), "--no-features"])
        out = capsys.readouterr()
        text = "".join((out.out + out.err).split())
        assert rc != 0 and part.name in text and "Traceback" not in text
    # re-ingesting the recording repairs its part
    rec = F.write(tmp_path / "earlier.mcap", F.make_frames(2, seed=5))
    ingest_recording(rec, storage)
    assert storage.read("frames").num_rows == 2 and not leftovers(store)


# --------------------------------------------------------------------------- model artefacts


def _artefact(store: Path, name: str, files: dict[str, bytes]) -> Path:
    def write(d: Path) -> None:
        (d / CONFIG_FILE).write_text(json.dumps(PipelineConfig().to_dict()))
        for n, data in files.items():
            (d / n).write_bytes(data)

    return Path(artefacts.save(Storage(store), name, "v000000000001", write, {"trained_at": "now"}))


def _torch_bytes(obj) -> bytes:
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


class _Evil:
    def __reduce__(self):
        return (Path("/tmp/peduncle-pwned").write_text, ("pwned",))


def test_model_artefacts_missing_damaged_or_incompatible(tmp_path):
    import torch

    store = tmp_path / "st"
    base = Storage(store)
    expect_clear(
        "model-missing",
        LookupError,
        lambda: detectors.load(base, "miniinception-all"),
        "miniinception-all",
    )
    path = _artefact(store, "miniinception-all", {})
    expect_clear(
        "model-weights-missing",
        ModelLoadError,
        lambda: detectors.load(base, "miniinception-all"),
        str(path),
    )
    path = _artefact(
        store, "miniinception-all", {WEIGHTS_FILE: _torch_bytes({"conv.weight": torch.zeros(3)})}
    )
    expect_clear(
        "model-incompatible-version",
        ModelLoadError,
        lambda: detectors.load(base, "miniinception-all"),
        str(path),
        "incompatible",
    )
    path = _artefact(store, "miniinception-all", {WEIGHTS_FILE: b"PK\x03\x04 truncated zip"})
    expect_clear(
        "model-weights-damaged",
        ModelLoadError,
        lambda: detectors.load(base, "miniinception-all"),
        str(path),
    )
    # a pickle that would run code: weights_only loading refuses it and runs nothing
    path = _artefact(store, "miniinception-all", {WEIGHTS_FILE: _torch_bytes({"x": _Evil()})})
    expect_clear(
        "model-weights-with-pickled-code",
        ModelLoadError,
        lambda: detectors.load(base, "miniinception-all"),
        str(path),
    )
    assert not Path("/tmp/peduncle-pwned").exists()
    # SVM: arrays only; an object array (a pickle) or missing arrays are refused
    import io

    def npz(**arrays) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    path = _artefact(store, "pfh-svm-all", {"svm.npz": npz(support_vectors=np.zeros((2, 36)))})
    expect_clear(
        "svm-arrays-missing", ModelLoadError, lambda: detectors.load(base, "pfh-svm-all"), str(path)
    )
    bad = np.array([_Evil()], dtype=object)
    path = _artefact(
        store,
        "pfh-svm-all",
        {
            "svm.npz": npz(
                support_vectors=bad,
                dual_coef=bad,
                intercept=0.0,
                gamma=1.0,
                mean=np.zeros(36),
                scale=np.ones(36),
            )
        },
    )
    expect_clear(
        "svm-pickled-object-array",
        ModelLoadError,
        lambda: detectors.load(base, "pfh-svm-all"),
        str(path),
    )
    path = _artefact(
        store,
        "pfh-svm-all",
        {
            "svm.npz": npz(
                support_vectors=np.zeros((2, 36)),
                dual_coef=np.zeros(5),
                intercept=0.0,
                gamma=1.0,
                mean=np.zeros(36),
                scale=np.ones(36),
            )
        },
    )
    expect_clear(
        "svm-incompatible-shapes",
        ModelLoadError,
        lambda: detectors.load(base, "pfh-svm-all"),
        str(path),
    )
    (path / "manifest.json").write_text("{not json")
    expect_clear(
        "model-manifest-damaged", ValueError, lambda: detectors.load(base, "pfh-svm-all"), str(path)
    )
    (path / "manifest.json").write_text("{}")
    expect_clear(
        "model-manifest-without-name",
        ModelLoadError,
        lambda: detectors.load(base, "pfh-svm-all"),
        str(path),
    )
    expect_clear(
        "model-ref-leaving-models",
        ValueError,
        lambda: detectors.load(base, "pfh-svm-all@../../x"),
        "../../x",
    )
    assert not Path("/tmp/peduncle-pwned").exists()


def test_svm_weights_file_name_is_the_one_the_registry_loads():
    from peduncle.models import svm

    assert svm.WEIGHTS_FILE == "svm.npz"


# --------------------------------------------------------------------------- security


@pytest.mark.parametrize(
    "value",
    [
        "../x",
        "..",
        "/abs",
        "a/b",
        "a\\b",
        "t1\n",
        ".hidden",
        "",
        "x" * 200,
        "a..b",
        "é",
        "a b",
        "~",
    ],
)
def test_partition_values_are_refused(value):
    with pytest.raises(ValueError, match="cannot be a partition value"):
        check_partition_value("trip", value)


@pytest.mark.parametrize(
    "meta",
    [
        {"cultivar": "ducati", "trip": "../../../escaped"},
        {"cultivar": "ducati", "trip": "/tmp/escaped"},
        {"cultivar": "../../escaped", "trip": "t1"},
        {"cultivar": "/tmp/escaped", "trip": "t1"},
        {"cultivar": "ducati", "date": "../../escaped"},
    ],
)
def test_metadata_paths_never_leave_the_storage_root(meta, frames, tmp_path):
    d = tmp_path / "deep" / "er"
    rec = DM.write_ros2(d / "in" / "r.mcap", DM.ros2_messages(frames), meta)
    before = {p for p in tmp_path.rglob("*")}
    store = d / "storage"
    with pytest.raises(RecordingError, match="is not a valid name"):
        ingest_recording(rec, Storage(str(store)))
    record("metadata-path-traversal", outcome="error")
    new = {p for p in tmp_path.rglob("*")} - before
    assert all(store in p.parents or p == store for p in new), new
    assert not Path("/tmp/escaped").exists()
    # the command line cannot smuggle one in either
    with pytest.raises(RecordingError, match="is not a valid name"):
        ingest_recording(rec, Storage(str(store)), IngestOptions(cultivar="ducati", trip="../x"))


def test_recording_named_with_dots_stays_a_column(frames, tmp_path):
    rec = DM.write_ros2(tmp_path / "..weird name ..mcap", DM.ros2_messages(frames), DM.META)
    store = tmp_path / "st"
    s = ingest_recording(rec, Storage(str(store)))
    assert s.ok
    files = [p for p in tmp_path.rglob("*.parquet")]
    assert files and all(store in p.parents for p in files)


def test_no_unsafe_deserialisation_in_the_package():
    root = Path(__file__).resolve().parents[2] / "peduncle"
    text = {p: p.read_text() for p in root.rglob("*.py")}
    for p, t in text.items():
        assert "import pickle" not in t and "joblib" not in t, p
        assert "allow_pickle=True" not in t, p
        for line in t.splitlines():
            if "torch.load(" in line:
                assert "weights_only=True" in line, (p, line)


def test_storage_copy_helper_is_independent(fresh):
    a, b = fresh(), fresh()
    assert a != b and (a / "datasets").is_dir() and (b / "datasets").is_dir()
    shutil.rmtree(a)
    assert (b / "datasets").is_dir()
