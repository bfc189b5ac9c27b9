"""The benchmark suite runs and writes well-formed records (no timing is asserted)."""

from __future__ import annotations

import importlib
import json
import math

import pytest

from peduncle_benchmarks import __main__ as bench_main
from peduncle_benchmarks import bench_end_to_end, bench_ingest, bench_models
from peduncle_benchmarks.common import RECORD_KEYS, SCHEMA, Record, format_table

MACHINE_KEYS = {"cores", "cpu", "python", "torch", "open3d", "sklearn"}


def check_record(r: dict) -> None:
    assert tuple(r) == RECORD_KEYS
    assert isinstance(r["name"], str) and "." in r["name"]
    assert isinstance(r["figure"], float) and math.isfinite(r["figure"]) and r["figure"] > 0
    assert isinstance(r["unit"], str) and r["unit"]
    assert isinstance(r["runs"], int) and r["runs"] >= 1
    assert r["spread"] is None or r["spread"] >= 0
    assert isinstance(r["notes"], dict)
    if r["baseline"] is None:
        assert r["ratio"] is None
    else:
        assert isinstance(r["baseline_name"], str) and r["baseline"] > 0
        assert r["ratio"] == pytest.approx(r["figure"] / r["baseline"])
    assert "published" not in (r["baseline_name"] or "")  # same-run baselines only


def test_ingest_suite_in_process(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_ingest, "FRAMES_QUICK", 4)
    out = tmp_path / "bench.json"
    assert bench_main.main(["--quick", "--only", "ingest", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["schema"] == SCHEMA and data["quick"] is True
    assert data["suites"] == ["ingest"] and data["failed"] == {}
    assert MACHINE_KEYS <= set(data["machine"]) and data["machine"]["cores"] >= 1
    names = [r["name"] for r in data["records"]]
    assert names == ["ingest.frames_per_s", "ingest.mb_per_s"]
    for r in data["records"]:
        check_record(r)
        assert r["notes"]["frames"] == 4


@pytest.mark.parametrize("module", [f"bench_{s}" for s in bench_main.SUITES] + ["scaling"])
def test_every_suite_imports(module):
    # the package's own imports (moved modules, renamed functions at import time) break here,
    # not minutes into a `peduncle bench` run
    mod = importlib.import_module(f"peduncle_benchmarks.{module}")
    assert callable(mod.main if module == "scaling" else mod.run)


def test_svm_benchmark_matches_sklearn():
    (rec,) = bench_models._svm(quick=True)
    check_record(rec.to_dict())
    assert rec.name == "models.svm_fast_decision"
    # float32 kernel, float64 sums: ~2e-6 of scikit-learn's, a ten-thousandth of a grid step
    assert rec.notes["max_abs_difference"] < 1e-5


def test_a_failing_suite_exits_1_and_is_recorded(tmp_path, monkeypatch):
    def boom(quick: bool = False):
        raise RuntimeError("broken on purpose")

    monkeypatch.setattr(bench_ingest, "run", boom)
    out = tmp_path / "bench.json"
    assert bench_main.main(["--quick", "--only", "ingest", "--out", str(out)]) == 1
    data = json.loads(out.read_text())
    assert "broken on purpose" in data["failed"]["ingest"] and data["records"] == []


def test_growth_verdict():
    steps = {k: dict.fromkeys(bench_end_to_end.STEPS, 1.0 * k) for k in (1, 2, 4)}
    flat = bench_end_to_end.growth_notes({1: 2, 2: 4, 4: 8}, {1: 2.0, 2: 4.0, 4: 8.0}, steps)
    assert flat["flat"] and flat["per_frame_ratio_4x_1x"] == pytest.approx(1.0)
    assert flat["fit_fixed_s_per_run"] == pytest.approx(0.0, abs=1e-9)
    # 3 s per run on top of 1 s per frame: per-frame time falls with size
    falls = bench_end_to_end.growth_notes({1: 2, 2: 4, 4: 8}, {1: 5.0, 2: 7.0, 4: 11.0}, steps)
    assert not falls["flat"] and falls["fit_fixed_s_per_run"] == pytest.approx(3.0)
    assert "fixed costs" in falls["verdict"]


def test_table_and_record_shape():
    recs = [
        Record("a.x", 2.0, "px/s", baseline=4.0, baseline_name="b", spread=0.1, runs=3),
        Record("a.y", 1.5e7, "points/s"),
    ]
    table = format_table(recs)
    assert "a.x" in table and "0.5x" in table and "1.5e+07" in table
    for r in recs:
        check_record(r.to_dict())
