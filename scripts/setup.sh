#!/usr/bin/env bash
# Set up the project's virtual environment on a fresh machine.
# Idempotent: a second run only checks that everything is in place.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${PEDUNCLE_VENV:-.venv}
PYTHON=${PYTHON:-python3}
# torch: this exact release is a CPU wheel on local disk; a looser requirement
# would pull a multi-GB CUDA build.
TORCH_SPEC=${PEDUNCLE_TORCH:-torch==2.13.0}

# Open3D's shared library links against libusb; without it `import open3d` fails.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing libusb-1.0-0 (needed by open3d)"
    if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

# The tests open the HTML reports in a real browser (headless Chromium screenshot).
if [ "${1:-}" = test ] && ! command -v chromium >/dev/null 2>&1; then
    echo "[setup] installing chromium (report rendering test)"
    if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating $VENV"
    "$PYTHON" -m venv "$VENV"
fi

# Everything this setup installs follows from these files: when they have not changed since the
# last complete setup, and the main packages are still there, there is nothing to do (a rerun
# takes a second: the packages are found, not imported).
STAMP="$VENV/.peduncle-setup${1:+-$1}"
WANT="$(cat pyproject.toml scripts/constraints.txt scripts/setup.sh | sha256sum | cut -c1-16)"
if [ "$(cat "$STAMP" 2>/dev/null)" = "$WANT" ] && "$VENV/bin/python" -c "
import importlib.util, sys
sys.exit(any(importlib.util.find_spec(m) is None for m in ('open3d', 'torch', 'mcap', 'prefect', 'peduncle')))
" 2>/dev/null; then
    echo "[setup] ok: up to date ($VENV)"
    exit 0
fi
rm -f "$STAMP"

PIP="$VENV/bin/python -m pip --disable-pip-version-check -q"
$PIP install --upgrade pip >/dev/null
# uv installs the same requirements in seconds where pip's resolver takes minutes. It does not
# read pip's configuration, so it is given the sources pip is configured with (index, extra
# indexes, find-links, constraints) and pip's rule of the best version over all indexes.
# PEDUNCLE_INSTALLER=pip, or uv failing to install, keeps pip.
INSTALL=($PIP install)
if [ "${PEDUNCLE_INSTALLER:-uv}" = uv ] && $PIP install uv >/dev/null 2>&1; then
    mapfile -t SOURCES < <("$VENV/bin/python" - <<'PY'
import subprocess, sys
flags = {"index-url": "--index-url", "extra-index-url": "--extra-index-url",
         "find-links": "--find-links", "constraint": "--constraint"}
listed = subprocess.run([sys.executable, "-m", "pip", "config", "list"],
                        capture_output=True, text=True).stdout
args = []
for line in listed.splitlines():  # key='value', e.g. global.extra-index-url='URL URL'
    key, _, value = line.partition("=")
    flag = flags.get(key.rsplit(".", 1)[-1])
    for v in value.strip().strip("'\"").split() if flag else ():
        if v not in args:
            args += [flag, v]
print("\n".join(args))
PY
    )
    CERT="$("$VENV/bin/python" -m pip config get global.cert 2>/dev/null || true)"
    if [ -n "$CERT" ] && [ -z "${SSL_CERT_FILE:-}" ]; then export SSL_CERT_FILE="$CERT"; fi
    INSTALL=("$VENV/bin/uv" pip install -q --python "$VENV/bin/python"
        --index-strategy unsafe-best-match "${SOURCES[@]}")
fi
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    echo "[setup] installing $TORCH_SPEC (CPU)"
    "${INSTALL[@]}" "$TORCH_SPEC"
fi
echo "[setup] installing peduncle${1:+[$1]}"
# the installed torch, whatever it is, stays: without this pin a dependency's loose torch
# requirement lets pip's resolver weigh a CUDA build (several GB of nvidia-* wheels)
TORCH_PIN="$(mktemp)"
trap 'rm -f "$TORCH_PIN"' EXIT
"$VENV/bin/python" -c "import torch; print('torch==' + torch.__version__)" >"$TORCH_PIN" 2>/dev/null
"${INSTALL[@]}" -e ".${1:+[$1]}" -c "$TORCH_PIN" -c scripts/constraints.txt
"$VENV/bin/python" -c "import open3d, torch, mcap, prefect; print('[setup] ok: torch', torch.__version__, '| open3d', open3d.__version__, '| prefect', prefect.__version__)"
echo "$WANT" >"$STAMP"
