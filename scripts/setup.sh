#!/usr/bin/env bash
# Create .venv and install gsg with every extra (tests included).
# torch: installed first, unpinned, so pip picks the newest build it may use. On this project's
# development machines pip is capped at torch 2.14.1 / torchvision 0.29.1 (a CUDA build that runs on
# the CPU, read from local disk); set GSG_TORCH to choose another, e.g.
#   GSG_TORCH="torch torchvision --index-url https://download.pytorch.org/whl/cpu" ./scripts/setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
# shellcheck disable=SC2086
.venv/bin/python -m pip install -q ${GSG_TORCH:-torch torchvision}
.venv/bin/python -m pip install -q -e ".[all]"
.venv/bin/python -c "import torch, gsg_core; print('gsg', gsg_core.__version__, 'with torch', torch.__version__)" >&2
# the browser test of gsg serve's page (tests/test_serve_page.py) needs Chromium and its driver,
# Debian packages; installed with apt where it is usable (root, or sudo without a password),
# otherwise the test skips and says why. Never fails the setup.
if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo -n"
  if command -v apt-get >/dev/null 2>&1 && { [ -z "$SUDO" ] || sudo -n true 2>/dev/null; }; then
    echo "setup: installing chromium and chromium-driver (apt) for the browser test" >&2
    { $SUDO apt-get update -qq && \
        $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; } \
      >/dev/null 2>&1 || echo "setup: apt could not install chromium: the browser test will skip" >&2
  else
    echo "setup: no chromium/chromedriver and no usable apt: the browser test will skip" >&2
  fi
fi
# compile and cache the numba kernels now (renderer, optimiser) with a tiny run, so that the first
# real run does not spend ~35 s compiling them
WARM=$(mktemp -d)
.venv/bin/gsg -q run --set source.frames=2 --set source.width=64 --set source.height=48 \
  --set mapping.final_iterations=2 --out "$WARM/map" >/dev/null
rm -rf "$WARM"
