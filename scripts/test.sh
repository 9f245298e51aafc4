#!/usr/bin/env bash
# Run the whole test suite (slow end-to-end tests included) with two torch threads.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
exec .venv/bin/python -m pytest -q "$@"
