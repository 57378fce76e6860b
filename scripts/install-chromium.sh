#!/usr/bin/env bash
# Debian's Chromium and ChromeDriver for the browser tests (`make test`); nothing else needs
# them. Skipped when chromium is on PATH or LASST_SKIP_CHROMIUM=1.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${LASST_SKIP_CHROMIUM:-0}" = "1" ] || command -v chromium >/dev/null 2>&1; then exit 0; fi
bash scripts/apt-install.sh chromium chromium-driver
