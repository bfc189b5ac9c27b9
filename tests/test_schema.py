"""Dataset schemas: list columns built from numpy arrays, and read back as arrays."""

import numpy as np
import pyarrow as pa
import pytest

from peduncle.schema import SchemaError, load_schema, table_rows


def _point_row(n: int, labelled: bool = True) -> dict:
    rng = np.random.default_rng(n)
    return {
        "recording": "r",
        "recording_sha256": "a" * 64,
        "stamp_ns": n,
        "pepper_index": 0,
        "n_points": n,
        "xyz": rng.random((n, 3), dtype=np.float32),
        "pixel_row": np.arange(n),
        "pixel_col": np.arange(n),
        "rgb": rng.integers(0, 256, (n, 3), dtype=np.uint8),
        "hsv": rng.integers(0, 256, (n, 3), dtype=np.uint8),
        "label": rng.integers(0, 3, n).astype(np.uint8) if labelled else None,
        "is_pepper": rng.random(n) < 0.5,
        "normals": None,
        "fpfh": rng.random((n, 33), dtype=np.float32),
        "split": "train",
        "build_hash": "b" * 16,
    }


def test_numpy_rows_give_the_table_python_lists_give():
    schema = load_schema("points")
    rows = [_point_row(5), _point_row(0), _point_row(3, labelled=False)]
    as_lists = [
        {k: v.ravel().tolist() if isinstance(v, np.ndarray) else v for k, v in r.items()}
        for r in rows
    ]
    assert schema.table(rows).equals(schema.table(as_lists))


def test_numpy_values_that_do_not_fit_the_type_are_refused():
    row = _point_row(2)
    row["pixel_row"] = np.array([1, 70_000])  # the column is int16
    with pytest.raises(SchemaError, match="points"):
        load_schema("points").table([row])


def test_table_rows_gives_arrays_for_list_columns():
    rows = [_point_row(4), _point_row(2, labelled=False)]
    table = load_schema("points").table(rows).slice(1)  # offsets of a slice start past zero
    [back] = table_rows(pa.concat_tables([table]), ("xyz", "label", "fpfh"))
    assert back["stamp_ns"] == 2 and back["label"] is None
    assert np.array_equal(back["xyz"], rows[1]["xyz"].ravel())
    assert np.array_equal(back["fpfh"].reshape(-1, 33), rows[1]["fpfh"])
    assert isinstance(back["hsv"], list)  # not asked for: a Python list as before
