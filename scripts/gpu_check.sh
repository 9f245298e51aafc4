#!/usr/bin/env bash
# GPU check of the renderers, for a machine with CUDA (target: under 5 minutes).
#   scripts/gpu_check.sh [PYTHON]        (default: python on PATH)
# Installs gsplat if missing (it builds/JIT-compiles its CUDA kernels on first use, a few minutes
# once), runs the gsplat parity tests (they must run, not skip), then the standard benchmark for
# gsplat and, for comparison on the same machine, cpu.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-python}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"

"$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device visible to torch')"
"$PY" -c "import gsplat" 2>/dev/null || "$PY" -m pip install --quiet "gsplat>=1.0"
"$PY" -c "from gsg_plugins.renderers.gsplat_backend import available as a; r = a(); print('gsplat available:', r); raise SystemExit(0 if r.ok else 1)"

echo "== parity tests (gsplat vs float64 brute force, gradients vs torch_reference)"
out=$(timeout 240 "$PY" -m pytest -q -rs tests/test_render_gsplat.py -p no:cacheprovider 2>&1) \
  || { echo "$out"; exit 1; }
echo "$out"
if echo "$out" | grep -qi "skipped"; then
  echo "gsplat parity tests were skipped: the check did not run" >&2
  exit 1
fi

echo "== benchmark (standard scene)"
for spec in "20000 320 240" "100000 640 480"; do
  set -- $spec
  timeout 120 "$PY" -m gsg_core.cli.main bench render --backend gsplat --gaussians "$1" --width "$2" --height "$3" --repeats 10 --json
done
timeout 120 "$PY" -m gsg_core.cli.main bench render --backend cpu --gaussians 20000 --width 320 --height 240 --repeats 3 --json || true
