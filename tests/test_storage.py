import json

import pyarrow as pa
import pytest

from peduncle.schema import SchemaError, load_schema
from peduncle.storage import Storage

KEY = "ab" * 16


def _row(**kw):
    row = {
        "site": None,
        "date": None,
        "robot": None,
        "source": "mcap",
        "recording": "r",
        "recording_sha256": KEY,
        "stamp_ns": 1,
        "depth_stamp_ns": None,
        "frame_id": None,
        "width": 2,
        "height": 2,
        "fx": None,
        "fy": None,
        "cx": None,
        "cy": None,
        "distortion_model": None,
        "distortion": None,
        "colour": b"png",
        "colour_format": "png",
        "depth": None,
        "depth_nonfinite_px": None,
        "labels": None,
        "pepper_boxes": None,
        "world_frame": None,
        "world_from_camera_rotation": None,
        "world_from_camera_translation": None,
    }
    row.update(kw)
    return row


def test_schemas_are_versioned_and_partition_columns_stay_in_the_path():
    s = load_schema("frames")
    assert s.version >= 1 and s.partitioning == ("cultivar", "trip")
    assert "cultivar" not in s.file_schema.names and "cultivar" in s.full_schema.names
    assert s.file_schema.metadata[b"peduncle.schema_version"] == str(s.version).encode()
    e = load_schema("ingest_errors")
    assert e.partitioning == () and "reason" in e.file_schema.names


def test_checked_on_write(tmp_path):
    st = Storage(str(tmp_path))
    with pytest.raises(SchemaError, match="colour has 1 null"):
        st.replace("frames", KEY, [_row(colour=None)], cultivar="c", trip="t")
    with pytest.raises(SchemaError, match=r"frames v\d+: "):
        st.replace("frames", KEY, [_row(width="wide")], cultivar="c", trip="t")
    schema = load_schema("frames")
    bad = pa.table({n: pa.array([], type=pa.string()) for n in schema.file_schema.names})
    with st.writer("frames", KEY, cultivar="c", trip="t") as w, pytest.raises(SchemaError):
        w.write_table(bad)
    with pytest.raises(ValueError, match="partitioned by"):
        st.replace("frames", KEY, [_row()], cultivar="c")
    with pytest.raises(ValueError, match="cannot be a partition value"):
        st.replace("frames", KEY, [_row()], cultivar="../x", trip="t")
    with pytest.raises(ValueError, match="bad part key"):
        st.replace("frames", "not-hex", [_row()], cultivar="c", trip="t")
    assert st.read("frames").num_rows == 0


def test_replace_is_atomic_and_keyed(tmp_path):
    st = Storage(str(tmp_path))
    st.replace("frames", KEY, [_row(stamp_ns=1), _row(stamp_ns=2)], cultivar="c", trip="t")
    before = st.read("frames")
    with pytest.raises(RuntimeError), st.writer("frames", KEY, cultivar="c", trip="t") as w:
        w.write_rows([_row(stamp_ns=3)])
        raise RuntimeError("crash in the middle of a write")
    assert st.read("frames").equals(before)
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    st.replace("frames", KEY, [_row(stamp_ns=9)], cultivar="c", trip="t")
    assert st.read("frames").column("stamp_ns").to_pylist() == [9]
    other = "cd" * 16
    st.replace("frames", other, [_row(stamp_ns=5, recording_sha256=other)], cultivar="c", trip="u")
    assert st.keys("frames") == sorted([KEY, other])
    t = st.read("frames", filter=pa.compute.field("trip") == "u")
    assert t.column("stamp_ns").to_pylist() == [5]
    st.replace("frames", KEY, [], cultivar="c", trip="t")  # no rows: the key is gone
    assert st.keys("frames") == [other]


def test_a_stray_or_moved_file_in_a_dataset_is_refused_not_read_as_data(tmp_path):
    """Sweep 3, G4: a `copy.parquet` beside a part was read as data (every frame twice), and a
    part moved into another partition folder became that cultivar's (Polars read the old one)."""
    from peduncle.storage import DatasetError

    st = Storage(str(tmp_path))
    st.replace("frames", KEY, [_row(stamp_ns=1)], cultivar="c", trip="2026-03-02")
    [part] = tmp_path.rglob(f"{KEY}.parquet")
    copy = part.with_name("copy.parquet")
    copy.write_bytes(part.read_bytes())
    with pytest.raises(DatasetError, match=r"copy\.parquet is not one of its parts"):
        st.read("frames")
    with pytest.raises(DatasetError, match="not one of its parts"):
        st.keys("frames")
    copy.rename(tmp_path / "datasets" / "frames" / f"{'ef' * 16}.parquet")  # no partition folders
    with pytest.raises(DatasetError, match="2 partition folder"):
        st.read("frames")
    (tmp_path / "datasets" / "frames" / f"{'ef' * 16}.parquet").unlink()
    other = part.parent.parent.parent / "cultivar=d" / part.parent.name
    other.mkdir(parents=True)
    part.rename(other / part.name)
    with pytest.raises(DatasetError, match="lies under cultivar=d but its rows say cultivar=c"):
        st.read("frames")
    (other / part.name).rename(part)  # put back: reads again (a percent-encoded trip folder)
    assert st.read("frames").column("trip").to_pylist() == ["2026-03-02"]


def test_fsspec_url_root():
    pytest.importorskip("fsspec")
    st = Storage("memory://peduncle-test-store")
    st.replace("frames", KEY, [_row()], cultivar="c", trip="t")
    st.replace("frames", KEY, [_row(stamp_ns=7)], cultivar="c", trip="t")
    t = st.read("frames")
    assert t.column("stamp_ns").to_pylist() == [7] and t.column("cultivar").to_pylist() == ["c"]


def test_file_url_and_env_root(tmp_path, monkeypatch):
    st = Storage(f"file://{tmp_path}/u")
    st.replace(
        "ingest_errors",
        KEY,
        [
            {
                "file": "f",
                "recording": "r",
                "recording_sha256": KEY,
                "level": "recording",
                "reason": "x",
            }
        ],
    )
    assert (tmp_path / "u" / "datasets" / "ingest_errors" / f"{KEY}.parquet").exists()
    monkeypatch.setenv("PEDUNCLE_STORAGE", str(tmp_path / "env"))
    assert Storage().root == str(tmp_path / "env")
    assert Storage(str(tmp_path / "x")).root == str(tmp_path / "x")


def test_schema_dir_override(tmp_path, monkeypatch):
    (tmp_path / "frames.json").write_text(
        json.dumps(
            {
                "name": "frames",
                "version": 2,
                "partitioning": [],
                "columns": [{"name": "a", "type": "list<struct<x:int32,y:list<float64>>>"}],
            }
        )
    )
    monkeypatch.setenv("PEDUNCLE_SCHEMAS", str(tmp_path))
    s = load_schema("frames")
    assert s.version == 2
    assert s.file_schema.field("a").type == pa.list_(
        pa.struct([("x", pa.int32()), ("y", pa.list_(pa.float64()))])
    )


def test_a_column_added_by_a_later_schema_version(tmp_path, monkeypatch):
    from peduncle.storage import DatasetError

    def schema(directory, version, extra):
        directory.mkdir()
        cols = [{"name": "c", "type": "string"}, {"name": "k", "type": "int64", "nullable": False}]
        (directory / "splits.json").write_text(
            json.dumps(
                {
                    "name": "splits",
                    "version": version,
                    "partitioning": ["c"],
                    "columns": cols + extra,
                }
            )
        )
        monkeypatch.setenv("PEDUNCLE_SCHEMAS", str(directory))

    schema(tmp_path / "v1", 1, [])
    s = Storage(tmp_path / "st")
    s.replace("splits", "a" * 32, [{"k": 1}, {"k": 2}], c="x")
    # version 2 adds a nullable column: the old part reads it as nulls
    schema(tmp_path / "v2", 2, [{"name": "added", "type": "float64"}])
    with monkeypatch.context() as m:  # judged from its footer, not read whole on every read
        m.setattr(Storage, "check_part", lambda *a: pytest.fail("an old part was read whole"))
        t = s.read("splits")
    assert t.column("added").to_pylist() == [None, None] and t.column("k").to_pylist() == [1, 2]
    # a required one cannot be made up: the part is named
    schema(tmp_path / "v3", 3, [{"name": "needed", "type": "float64", "nullable": False}])
    with pytest.raises(DatasetError, match="has no column needed"):
        s.read("splits")


def test_a_storage_root_that_is_a_file_is_refused(tmp_path):
    (f := tmp_path / "passwd").write_text("root:x:0:0")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        Storage(str(f))
