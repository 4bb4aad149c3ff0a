#!/usr/bin/env bash
# Install the stack into ./.venv from the repo's own files (CPU PyTorch pinned by constraints.txt).
# Also installs Debian's chromium for the dashboard's browser test when run as root with apt-get.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "installing chromium (headless browser for the dashboard test)..."
  (apt-get update -qq && apt-get install -y -qq chromium) >/tmp/d2oc-apt.log 2>&1 \
    || echo "warning: chromium install failed (see /tmp/d2oc-apt.log); the browser test will fail"
fi
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c constraints.txt -e ".[test]"
echo "compiling Stage C's loops, the kernel map's loops and the quadrotor's (numba, once per install, ~60 s)..."
.venv/bin/python -c "from onboard.core import kernel, stage_c; from sim_vehicle.world import quadrotor_loops; stage_c.warm(); kernel.warm(); quadrotor_loops.warm()"
echo "installed into $(pwd)/.venv"
