#!/usr/bin/env bash
# Install everything lasst needs on a fresh Debian/Ubuntu machine: Python packages (CPU torch
# unless a torch is already installed), the npm packages of the study viewer, and Debian's
# Chromium for the browser tests. Safe to re-run; each step is skipped when already satisfied.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! "$PY" -c "import torch" 2>/dev/null; then
    # The CPU build; a user with a GPU installs their own CUDA torch first and keeps it.
    "$PY" -m pip install --quiet "torch==2.13.0"
fi
"$PY" -m pip install --quiet -e ".[server,test]"

if [ -f package-lock.json ]; then
    if [ ! -d node_modules/three ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then
        npm ci --no-audit --no-fund --loglevel=error
    fi
fi

if [ "${LASST_SKIP_CHROMIUM:-0}" != "1" ] && ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = "0" ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium chromium-driver >/dev/null
fi
