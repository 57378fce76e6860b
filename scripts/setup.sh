#!/usr/bin/env bash
# Install what lasst needs on a Debian/Ubuntu machine: the Debian packages whose libraries the
# wheels load (scripts/system-packages.txt), the Python packages (CPU torch unless a torch is
# already installed) and the npm packages of the study viewer. Chromium, for the browser tests
# only, is installed by scripts/install-chromium.sh (`make test`). Safe to re-run; each step is
# skipped when already satisfied.
#
# Python environment: an active virtual environment ($VIRTUAL_ENV) or $PYTHON when given,
# otherwise the project's own .venv, created here (a stock Debian python3 refuses pip installs
# outside a virtual environment). `scripts/setup.sh --which-python` prints that interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."

which_python() {
    if [ -n "${PYTHON:-}" ]; then echo "$PYTHON"
    elif [ -n "${VIRTUAL_ENV:-}" ]; then echo "$VIRTUAL_ENV/bin/python"
    else echo "$PWD/.venv/bin/python"
    fi
}
if [ "${1:-}" = "--which-python" ]; then which_python; exit 0; fi
PY=$(which_python)
EXTRAS=${LASST_EXTRAS:-server,test}

# System libraries: only the missing ones, so a prepared machine needs no root.
missing=()
while read -r pkg; do
    [ -z "$pkg" ] && continue
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < <(sed 's/#.*//' scripts/system-packages.txt)
if [ ${#missing[@]} -gt 0 ]; then
    bash scripts/apt-install.sh --no-install-recommends "${missing[@]}"
fi

if [ ! -x "$PY" ]; then
    if [ "$PY" != "$PWD/.venv/bin/python" ]; then
        echo "setup: $PY does not exist" >&2; exit 1
    fi
    echo "setup: creating the project virtual environment .venv (activate it with: source .venv/bin/activate)"
    if ! python3 -m venv .venv; then
        echo "setup: python3 cannot create a virtual environment; install Debian's python3-venv" \
             "(apt-get install python3-venv) and run make setup again" >&2
        rm -rf .venv; exit 1
    fi
fi

if ! "$PY" -c "import torch" 2>/dev/null; then
    # The CPU build; a user with a GPU installs their own CUDA torch first and keeps it.
    "$PY" -m pip install --quiet "torch==2.13.0"
fi
"$PY" -m pip install --quiet -e ".[$EXTRAS]"

# A node_modules that is a symlink is another checkout's: npm ci would empty it, so leave it.
if [ -f package-lock.json ] && [ ! -L node_modules ]; then
    if [ ! -d node_modules/three ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then
        npm ci --no-audit --no-fund --loglevel=error
    fi
fi
