"""Dataset schemas: ``schemas/<name>.json`` (versioned), shipped inside the package as
``peduncle.schemas``; every write is checked against its dataset's schema.

``$PEDUNCLE_SCHEMAS`` points at another folder of schemas (tests of a schema change).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cache, cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

SCHEMAS_ENV = "PEDUNCLE_SCHEMAS"


class SchemaError(ValueError):
    """A table does not match its dataset's schema."""


# --------------------------------------------------------------------------- schemas


def _parse_type(text: str) -> pa.DataType:
    text = text.strip()
    simple = {
        "string": pa.string(),
        "binary": pa.binary(),
        "int64": pa.int64(),
        "int32": pa.int32(),
        "int16": pa.int16(),
        "uint8": pa.uint8(),
        "float64": pa.float64(),
        "float32": pa.float32(),
        "bool": pa.bool_(),
    }
    if text in simple:
        return simple[text]
    if text.startswith("list<") and text.endswith(">"):
        return pa.list_(_parse_type(text[5:-1]))
    if text.startswith("struct<") and text.endswith(">"):
        fields = []
        depth, start, inner = 0, 0, text[7:-1]
        parts = []
        for i, ch in enumerate(inner):
            depth += ch == "<"
            depth -= ch == ">"
            if ch == "," and depth == 0:
                parts.append(inner[start:i])
                start = i + 1
        parts.append(inner[start:])
        for part in parts:
            name, _, typ = part.partition(":")
            fields.append(pa.field(name.strip(), _parse_type(typ)))
        return pa.struct(fields)
    raise SchemaError(f"unknown column type {text!r}")


@dataclass(frozen=True)
class DatasetSchema:
    name: str
    version: int
    partitioning: tuple[str, ...]
    columns: tuple[tuple[str, pa.DataType, bool], ...]  # (name, type, nullable)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DatasetSchema:
        cols = tuple(
            (c["name"], _parse_type(c["type"]), bool(c.get("nullable", True)))
            for c in data["columns"]
        )
        names = [c[0] for c in cols]
        if len(set(names)) != len(names):
            raise SchemaError(f"schema {data['name']}: duplicate column names")
        part = tuple(data.get("partitioning", ()))
        missing = [p for p in part if p not in names]
        if missing:
            raise SchemaError(f"schema {data['name']}: partition columns {missing} not in columns")
        return cls(data["name"], int(data["version"]), part, cols)

    @property
    def _metadata(self) -> dict[bytes, bytes]:
        return {
            b"peduncle.schema": self.name.encode(),
            b"peduncle.schema_version": str(self.version).encode(),
        }

    @cached_property  # asked for per part read and written
    def file_schema(self) -> pa.Schema:
        """What a writer hands over (rows, tables): every column except the partition columns,
        which come from the part's partition."""
        return pa.schema(
            [
                pa.field(n, t, nullable=null)
                for n, t, null in self.columns
                if n not in self.partitioning
            ],
            metadata=self._metadata,
        )

    @cached_property  # asked for per part read and written
    def part_schema(self) -> pa.Schema:
        """What each Parquet part holds: `file_schema`, then the partition columns again (their
        values are in the path too). Stored in the file so that Polars reads them with the
        file's type, string, not as the date or number a value looks like (`peduncle.storage`);
        last, so the other columns keep their places. Parts written before that lack them."""
        fields = {n: pa.field(n, t, nullable=null) for n, t, null in self.columns}
        return pa.schema(
            [*self.file_schema, *(fields[p] for p in self.partitioning)], metadata=self._metadata
        )

    @cached_property  # asked for per part read and written
    def full_schema(self) -> pa.Schema:
        return pa.schema([pa.field(n, t, nullable=null) for n, t, null in self.columns])

    def table(self, rows: list[dict[str, Any]]) -> pa.Table:
        """Rows (dicts; partition columns ignored) as a checked table of the file schema."""
        schema = self.file_schema
        try:  # column by column: several times faster than from_pylist for wide binary rows
            arrays = [_column([r.get(f.name) for r in rows], f.type) for f in schema]
            table = pa.Table.from_arrays(arrays, schema=schema)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError) as exc:
            raise SchemaError(f"{self.name} v{self.version}: {exc}") from exc
        self.check(table)
        return table

    def check(self, table: pa.Table | pa.RecordBatch) -> None:
        expected = self.file_schema
        if table.schema.names != expected.names:
            raise SchemaError(
                f"{self.name} v{self.version}: columns {table.schema.names} "
                f"do not match the schema's {expected.names}"
            )
        for f in expected:
            col = table.column(f.name)
            if not col.type.equals(f.type):
                raise SchemaError(
                    f"{self.name} v{self.version}: column {f.name} is {col.type}, "
                    f"the schema says {f.type}"
                )
            if not f.nullable and col.null_count:
                raise SchemaError(
                    f"{self.name} v{self.version}: column {f.name} has "
                    f"{col.null_count} null(s) but is not nullable"
                )


def _column(values: list, typ: pa.DataType) -> pa.Array:
    """One column; a list column whose values are numpy arrays is built from their
    concatenation (a points row holds ~10^5 numbers: as Python lists they cost more than the
    features themselves). Arrow's safe cast still refuses what does not fit the type."""
    if not (pa.types.is_list(typ) and any(isinstance(v, np.ndarray) for v in values)):
        return pa.array(values, type=typ)
    parts = [None if v is None else np.asarray(v).ravel() for v in values]
    offsets = np.zeros(len(parts) + 1, np.int32)
    np.cumsum([0 if a is None else len(a) for a in parts], out=offsets[1:])
    present = [a for a in parts if a is not None]
    flat = np.concatenate(present) if present else np.zeros(0, np.float32)
    child = pa.array(flat, type=typ.value_type)
    mask = pa.array([a is None for a in parts], pa.bool_())
    return pa.ListArray.from_arrays(pa.array(offsets), child, mask=mask, type=typ)


def table_rows(table: pa.Table, arrays: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """A table's rows as dicts, with the list columns named in `arrays` as numpy arrays (views
    into the table; None where null) instead of Python lists."""
    names = [n for n in table.column_names if n not in arrays]
    rows = table.select(names).to_pylist()
    for name in arrays:
        col = table.column(name).combine_chunks()
        offsets = col.offsets.to_numpy()
        values = col.values.to_numpy(zero_copy_only=False)
        valid = col.is_valid().to_numpy(zero_copy_only=False)
        for i, row in enumerate(rows):
            row[name] = values[offsets[i] : offsets[i + 1]] if valid[i] else None
    return rows


def schemas_dir() -> Path:
    """The folder of schemas: $PEDUNCLE_SCHEMAS, else the package's own."""
    override = os.environ.get(SCHEMAS_ENV)
    return Path(override) if override else Path(str(resources.files("peduncle.schemas")))


@cache
def _load_schema(directory: str, name: str) -> DatasetSchema:
    path = Path(directory) / f"{name}.json"
    if not path.exists():
        raise SchemaError(f"no schema for dataset {name!r} ({path} is missing)")
    data = json.loads(path.read_text())
    if data.get("name") != name:
        raise SchemaError(f"{path}: names dataset {data.get('name')!r}, expected {name!r}")
    return DatasetSchema.from_dict(data)


def load_schema(name: str) -> DatasetSchema:
    return _load_schema(str(schemas_dir()), name)
