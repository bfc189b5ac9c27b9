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
PIP="$VENV/bin/python -m pip --disable-pip-version-check -q"
$PIP install --upgrade pip >/dev/null
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    echo "[setup] installing $TORCH_SPEC (CPU)"
    $PIP install "$TORCH_SPEC"
fi
echo "[setup] installing peduncle${1:+[$1]}"
# the installed torch, whatever it is, stays: without this pin a dependency's loose torch
# requirement lets pip's resolver weigh a CUDA build (several GB of nvidia-* wheels)
TORCH_PIN="$(mktemp)"
trap 'rm -f "$TORCH_PIN"' EXIT
"$VENV/bin/python" -c "import torch; print('torch==' + torch.__version__)" >"$TORCH_PIN" 2>/dev/null
$PIP install -e ".${1:+[$1]}" -c "$TORCH_PIN" -c scripts/constraints.txt
"$VENV/bin/python" -c "import open3d, torch, mcap, prefect; print('[setup] ok: torch', torch.__version__, '| open3d', open3d.__version__, '| prefect', prefect.__version__)"
