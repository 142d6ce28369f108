#!/usr/bin/env bash
# One-shot set-up on a fresh machine: system GL libraries (headless EGL for the renderer),
# a virtual environment in .venv, the CPU build of PyTorch, then ParkSim with its extras at the
# versions pinned in constraints.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

need=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libgl1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  echo "setup: installing system packages: ${need[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# the CPU wheel of torch first (any other version would download a multi-GB CUDA build)
.venv/bin/python -m pip install -q torch==2.13.0
# the exact versions CI tested (constraints.txt; regenerate with scripts/constraints.py)
.venv/bin/python -m pip install -q -c constraints.txt -e ".[dev,ray,bench]"
echo "setup: done (.venv)"
