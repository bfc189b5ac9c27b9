"""The distribution: what `pip install .` puts into site-packages (no editable checkout)."""

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAPPED = {
    "peduncle.schemas": "schemas",
    "peduncle_flows": "flows",
    "peduncle_benchmarks": "benchmarks",
}


def test_every_package_folder_is_listed():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "peduncle").rglob("__init__.py")
    }
    assert listed == found | set(MAPPED)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    src = out / "src"  # a copy: building writes build/ and *.egg-info beside the sources
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(".*", "build", "*.egg-info", "storage", "__pycache__"),
    )
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(out), str(src)],
        check=True,
        capture_output=True,
        cwd=out,
    )
    (path,) = out.glob("peduncle-*.whl")
    with zipfile.ZipFile(path) as z:
        return set(z.namelist())


def test_nothing_installs_under_a_generic_top_level_name(wheel):
    top = {n.split("/", 1)[0] for n in wheel}
    assert {t for t in top if not t.endswith(".dist-info")} == {
        "peduncle",
        "peduncle_flows",
        "peduncle_benchmarks",
    }


def test_schemas_templates_and_data_ship_inside(wheel):
    schemas = {p.name for p in (ROOT / "schemas").glob("*.json")}
    assert {f"peduncle/schemas/{s}" for s in schemas} <= wheel
    assert "peduncle/report/templates/report.html.j2" in wheel
    assert "peduncle/data/greenhouse.toml" in wheel
    assert "peduncle/data/foxglove_layout.json" in wheel
    assert "peduncle_flows/field_trip.py" in wheel
