"""The package imports no Prefect: only `peduncle run` / `peduncle bench` bring it, when run."""

import subprocess
import sys

CODE = """
import importlib, pkgutil, sys
import peduncle

failed = []
names = [
    m.name
    for m in pkgutil.walk_packages(peduncle.__path__, "peduncle.", onerror=failed.append)
]
for name in names:
    importlib.import_module(name)
assert not failed, failed
assert "peduncle.cli.parser" in names and "peduncle.cli.run" in names, names
from peduncle.cli import build_parser

build_parser().parse_args(["run", "field-trip", "--inbox", "x"])
build_parser().parse_args(["bench", "--quick"])
found = sorted(m for m in sys.modules if m.split(".")[0] in ("prefect", "peduncle_flows", "peduncle_benchmarks"))
print(" ".join(found))
sys.exit(1 if found else 0)
"""


def test_no_module_of_the_package_imports_prefect():
    # a fresh interpreter: the other tests' imports would hide one
    r = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
