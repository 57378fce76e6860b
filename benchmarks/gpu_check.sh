#!/usr/bin/env bash
# The GPU readiness check: one prepared run for a machine with a CUDA GPU (about 5-8 minutes on
# an H100), writing gpu_check.json and PNGs under $OUT (or --out DIR).
#
#   benchmarks/gpu_check.sh                      # cuda, 700 iterations, $LASST_CLIP_MODEL
#   benchmarks/gpu_check.sh --device cpu --quick # every step, a few iterations (the test runs this)
#
# Options: --device DEV, --quick, --out DIR, --clip MODEL (default $LASST_CLIP_MODEL, else
# openai/clip-vit-base-patch32), --scan DIR (default ../shared/scans/scene0470_00 beside the
# checkout), --steps stylise,bench,job,agreement. What each step measures: benchmarks/gpu_check.py
# and docs/speed.md ("On a GPU"). Exit 0 when every step ran, 1 when one failed (the JSON holds
# its error and the others' results), 2 for bad options.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"
if [[ -x "$here/../.venv/bin/python" && -z "${PYTHON:-}" ]]; then
    python="$here/../.venv/bin/python"
fi
export PYTHONUNBUFFERED=1 HF_HUB_OFFLINE="${HF_HUB_OFFLINE:-1}"
exec "$python" "$here/gpu_check.py" "$@"
