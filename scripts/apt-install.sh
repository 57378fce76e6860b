#!/usr/bin/env bash
# apt-get install the given Debian packages, as root or through sudo, waiting for a dpkg/apt
# lock held by another apt run (up to 10 minutes) instead of failing on it.
#   scripts/apt-install.sh [--no-install-recommends] PACKAGE...
set -euo pipefail
OPTS=()
if [ "${1:-}" = "--no-install-recommends" ]; then OPTS+=("$1"); shift; fi
[ $# -gt 0 ] || exit 0
if [ "$(id -u)" = "0" ]; then SUDO=""
elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"
else
    echo "error: these Debian packages are missing and installing them needs root: $*" >&2
    echo "       run: apt-get install $*" >&2
    exit 1
fi
WAIT=(-o DPkg::Lock::Timeout=600)
echo "installing Debian packages: $*"
$SUDO apt-get "${WAIT[@]}" update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get "${WAIT[@]}" install -y -qq "${OPTS[@]}" "$@" >/dev/null
