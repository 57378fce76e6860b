#!/usr/bin/env bash
# Install what lasst needs on a Debian/Ubuntu machine: the Debian packages whose libraries the
# wheels load (scripts/system-packages.txt), the Python packages (CPU torch unless a torch is
# already installed) and the npm packages (three.js for the 3D viewers, Swagger UI and Redoc for
# the API docs). Chromium, for the browser tests only, is installed by
# scripts/install-chromium.sh (`make test`). Safe to re-run; each step says what it does and is
# skipped when already satisfied.
#
# `scripts/setup.sh --if-changed` (what `make serve` and `make test` run) does nothing when the
# last complete setup of this interpreter saw the same pyproject.toml, package-lock.json and
# scripts/system-packages.txt (their hashes are in .lasst-setup.stamp) and the npm packages are
# there; otherwise it is the whole setup.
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
# What running the service needs; `make test` asks for the test tools too (LASST_EXTRAS=server,test).
EXTRAS=${LASST_EXTRAS:-server}
STAMP=.lasst-setup.stamp

# What a setup depends on: the interpreter, the extras and the three files that list packages.
fingerprint() {
    echo "python $PY"
    echo "extras $EXTRAS"
    sha256sum pyproject.toml package-lock.json scripts/system-packages.txt
}
npm_packages_present() {
    "$PY" -c 'import json, os, sys
pkg = json.load(open("package.json"))
deps = {**pkg.get("dependencies", {}), **pkg.get("devDependencies", {})}
sys.exit(0 if all(os.path.isfile(os.path.join("node_modules", n, "package.json")) for n in deps) else 1)' 2>/dev/null
}
if [ "${1:-}" = "--fingerprint" ]; then fingerprint; exit 0; fi
if [ "${1:-}" = "--if-changed" ]; then
    why=""
    if [ ! -f "$STAMP" ]; then why="no complete setup is recorded in $STAMP"
    else
        # A setup with more extras than asked for covers this one (`make serve` after `make test`).
        recorded=$(sed -n 's/^extras //p' "$STAMP" | tr ',' '\n')
        lacking=$(echo "$EXTRAS" | tr ',' '\n' | grep -vxF -f <(echo "$recorded") || true)
        changed=$({ diff <(grep -v '^extras ' "$STAMP") <(fingerprint | grep -v '^extras ') || true; } \
                  | sed -n 's/^> //p' | awk '{ print ($1 == "python") ? "the " $1 : $2 }' | paste -sd' ' -)
        [ -n "$lacking" ] && changed="${changed:+$changed }the extras ($(echo $lacking | tr ' ' ','))"
        if [ -n "$changed" ]; then why="changed since the last setup: $changed"
        elif [ ! -x "$PY" ]; then why="$PY does not exist"
        elif ! npm_packages_present; then why="node_modules lacks a package of package.json"
        fi
    fi
    if [ -z "$why" ]; then
        echo "setup: up to date (pyproject.toml, package-lock.json and scripts/system-packages.txt as at the last setup); nothing to install"
        exit 0
    fi
    echo "setup: $why: installing"
fi
rm -f "$STAMP"   # written again only once every step below has succeeded

# System libraries: only the missing ones, so a prepared machine needs no root.
echo "setup: [1/4] Debian packages of scripts/system-packages.txt"
missing=()
while read -r pkg; do
    [ -z "$pkg" ] && continue
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < <(sed 's/#.*//' scripts/system-packages.txt)
if [ ${#missing[@]} -gt 0 ]; then
    bash scripts/apt-install.sh --no-install-recommends "${missing[@]}"
else
    echo "setup:       none missing"
fi

echo "setup: [2/4] Python environment: $PY"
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

echo "setup: [3/4] Python packages: torch, then lasst with its [$EXTRAS] extras (pip shows its progress)"
if ! "$PY" -c "import torch" 2>/dev/null; then
    # The CPU build; a user with a GPU installs their own CUDA torch first and keeps it.
    echo "setup:       torch is not installed: installing the CPU build torch==2.13.0 (about 200 MB)"
    "$PY" -m pip install --disable-pip-version-check "torch==2.13.0"
else
    echo "setup:       torch $("$PY" -c 'import torch; print(torch.__version__)') is installed: kept"
fi
"$PY" -m pip install --disable-pip-version-check -e ".[$EXTRAS]"

# A node_modules that is a symlink is another checkout's: npm ci would empty it, so leave it.
echo "setup: [4/4] npm packages of package-lock.json (three, swagger-ui-dist, redoc; gltf-validator for the tests)"
if [ -f package-lock.json ] && [ ! -L node_modules ]; then
    if ! npm_packages_present || [ package-lock.json -nt node_modules/.package-lock.json ]; then
        npm ci --no-audit --no-fund
    else
        echo "setup:       node_modules is up to date"
    fi
elif [ -L node_modules ]; then
    echo "setup:       node_modules links to another checkout's: left as it is"
fi
# Keep the union of the extras installed so far: the environment still has them all.
if [ -n "${recorded:-}" ]; then
    EXTRAS=$(printf '%s\n' $recorded $(echo "$EXTRAS" | tr ',' ' ') | sort -u | paste -sd, -)
fi
fingerprint > "$STAMP"
echo "setup: done ($PY); \`make serve\` starts the service"
