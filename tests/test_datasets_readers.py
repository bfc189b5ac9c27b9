"""Datasets read right everywhere: DuckDB and Polars, with their usual Hive calls, read the
partition columns as strings, also a trip named by its date (`peduncle.storage`)."""

import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from peduncle.storage import Storage, partition_segment
from tests.test_storage import _row

duckdb = pytest.importorskip("duckdb")
pl = pytest.importorskip("polars")

TRIP, OTHER = "2026-03-02", "2026-04-01"  # every trip a date: readers would take them for dates
KEYS = {TRIP: "ab" * 16, OTHER: "cd" * 16}


def _glob(store: Path, name: str) -> str:
    return str(store / "datasets" / name / "**" / "*.parquet")


def _write(store: Path, trips=(TRIP, OTHER), cultivar: str = "ducati") -> Storage:
    st = Storage(store)
    for trip in trips:
        key = KEYS.get(trip, "ef" * 16)
        rows = [_row(recording_sha256=key, stamp_ns=i) for i in range(2)]
        st.replace("frames", key, rows, cultivar=cultivar, trip=trip)
        st.replace(
            "splits",
            key,
            [{"recording": "r", "split": "test", "seed": 0}],
            cultivar=cultivar,
            trip=trip,
        )
    return st


def _duckdb(glob: str, sql: str, hive: bool = True) -> list[tuple]:
    option = ", hive_partitioning=true" if hive else ""  # without: DuckDB detects the layout
    return duckdb.sql(sql.format(t=f"read_parquet('{glob}'{option})")).fetchall()


@pytest.mark.parametrize("name", ["frames", "splits"])
@pytest.mark.parametrize("hive", [True, False])
def test_duckdb_reads_a_date_named_trip_as_a_string(tmp_path, name, hive):
    _write(tmp_path)
    glob = _glob(tmp_path, name)
    got = _duckdb(glob, "SELECT DISTINCT typeof(cultivar), typeof(trip) FROM {t}", hive)
    assert got == [("VARCHAR", "VARCHAR")]
    assert _duckdb(glob, f"SELECT count(*) FROM {{t}} WHERE trip = '{TRIP}'", hive) == [
        (2 if name == "frames" else 1,)
    ]
    got = _duckdb(glob, "SELECT cultivar, trip FROM {t} GROUP BY ALL ORDER BY trip", hive)
    assert got == [("ducati", TRIP), ("ducati", OTHER)]


@pytest.mark.parametrize("name", ["frames", "splits"])
def test_polars_reads_a_date_named_trip_as_a_string(tmp_path, name):
    _write(tmp_path)
    for source in (_glob(tmp_path, name), str(tmp_path / "datasets" / name)):
        lf = pl.scan_parquet(source, hive_partitioning=True)
        schema = lf.collect_schema()
        assert schema["trip"] == pl.String and schema["cultivar"] == pl.String
        got = lf.filter((pl.col("trip") == TRIP) & (pl.col("cultivar") == "ducati")).collect()
        assert got.height == (2 if name == "frames" else 1)
        assert set(got["trip"].to_list()) == {TRIP}


@pytest.mark.parametrize("value", ["42", "20260302", "1.5", "inf", "Infinity", "epoch", "t1"])
def test_values_that_look_like_dates_or_numbers_stay_strings(tmp_path, value):
    """DuckDB casts a digit-led value, and `inf` / `epoch` too, to a date or a number."""
    _write(tmp_path, trips=(value,))
    glob = _glob(tmp_path, "frames")
    assert _duckdb(glob, "SELECT DISTINCT typeof(trip), trip FROM {t}") == [("VARCHAR", value)]
    lf = pl.scan_parquet(glob, hive_partitioning=True)
    assert lf.collect_schema()["trip"] == pl.String
    assert lf.filter(pl.col("trip") == value).collect().height == 2


def test_peduncle_reads_as_before(tmp_path):
    st = _write(tmp_path)
    t = st.read("frames")
    assert t.schema.names[:2] == ["cultivar", "trip"] and t.schema.names[-1] != "trip"
    assert (
        t.schema.field("trip").type == pa.string()
        and t.schema.field("cultivar").type == pa.string()
    )
    assert sorted(set(t.column("trip").to_pylist())) == [TRIP, OTHER]
    only = st.read("frames", filter=ds.field("trip") == TRIP)
    assert only.num_rows == 2 and set(only.column("cultivar").to_pylist()) == {"ducati"}
    assert partition_segment("trip", TRIP) == "trip=%32026-03-02"
    assert partition_segment("cultivar", "ducati") == "cultivar=ducati"  # plain where it can be
    # pyarrow's own discovery, told the partitioning (docs/ingest.md)
    part = ds.HivePartitioning(pa.schema([("cultivar", pa.string()), ("trip", pa.string())]))
    got = pq.read_table(tmp_path / "datasets" / "frames", partitioning=part)
    assert sorted(set(got.column("trip").to_pylist())) == [TRIP, OTHER]


def _to_old_layout(store: Path, name: str, key: str) -> Path:
    """A part as peduncle wrote it before: partition columns in the path only, unencoded."""
    (new,) = (store / "datasets" / name).rglob(f"{key}.parquet")
    table = pq.read_table(new, partitioning=None)
    old_dir = Path(str(new.parent).replace(partition_segment("trip", TRIP), f"trip={TRIP}"))
    os.makedirs(old_dir, exist_ok=True)
    old = old_dir / new.name
    pq.write_table(table.drop_columns(["cultivar", "trip"]), old)
    new.unlink()
    return old


def test_parts_written_before_still_read(tmp_path):
    st = _write(tmp_path)
    before = {n: st.read(n).sort_by("trip") for n in ("frames", "splits")}
    old = {n: _to_old_layout(tmp_path, n, KEYS[TRIP]) for n in ("frames", "splits")}
    for n, table in before.items():
        assert st.read(n).sort_by("trip").equals(table)
        assert st.read(n, filter=ds.field("trip") == TRIP).num_rows == (2 if n == "frames" else 1)
    # a mix of old and new parts still reads as strings in DuckDB and Polars
    glob = _glob(tmp_path, "frames")
    assert _duckdb(glob, "SELECT DISTINCT typeof(trip) FROM {t}") == [("VARCHAR",)]
    lf = pl.scan_parquet(glob, hive_partitioning=True)
    assert lf.filter(pl.col("trip") == TRIP).collect().height == 2
    # writing the key again moves it to the new layout
    st.replace(
        "frames", KEYS[TRIP], [_row(recording_sha256=KEYS[TRIP])], cultivar="ducati", trip=TRIP
    )
    assert not old["frames"].exists()
    assert st.read("frames", filter=ds.field("trip") == TRIP).num_rows == 1


def test_a_root_of_old_parts_only_reads_in_peduncle(tmp_path):
    st = _write(tmp_path, trips=(TRIP,))
    before = st.read("frames")
    _to_old_layout(tmp_path, "frames", KEYS[TRIP])
    shutil.rmtree(
        tmp_path / "datasets" / "frames" / "cultivar=ducati" / partition_segment("trip", TRIP)
    )
    assert st.read("frames").equals(before)
