#!/usr/bin/env bash
# Debian's WebKitGTK WebDriver (webkit2gtk-driver, the WebKitWebDriver binary) and Firefox ESR
# for the study's smoke tests in the two other engines (tests/study_app/test_study_engines.py,
# marked `engines`); Firefox is driven through Marionette (marionette-driver from PyPI, in the
# `test` extra), since Debian has no geckodriver. Skipped when both are on PATH or
# LASST_SKIP_OTHER_BROWSERS=1.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${LASST_SKIP_OTHER_BROWSERS:-0}" = "1" ]; then exit 0; fi
if command -v WebKitWebDriver >/dev/null 2>&1 && command -v firefox-esr >/dev/null 2>&1 \
    && command -v xvfb-run >/dev/null 2>&1; then exit 0; fi
# WebKitGTK draws into a display even when driven: Xvfb gives it one (xvfb-run).
bash scripts/apt-install.sh webkit2gtk-driver firefox-esr xvfb
