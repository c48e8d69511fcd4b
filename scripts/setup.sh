#!/usr/bin/env bash
# Create .venv (if needed) and install armor-mav with its test tools. Idempotent.
#
# torch==2.13.0 is pinned in pyproject.toml. From PyPI's default index that is the multi-GB CUDA build on
# most machines; set TORCH_INDEX to install it from another index first, e.g. PyTorch's CPU-only one:
#   TORCH_INDEX=https://download.pytorch.org/whl/cpu bash scripts/setup.sh
# (the Dockerfile does the same with the same variable). Without TORCH_INDEX, pip takes whatever build the
# machine's own index offers (on this project's CI machines: the CPU wheel).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
if [ -n "${TORCH_INDEX:-}" ]; then
  .venv/bin/python -m pip install --quiet --index-url "$TORCH_INDEX" torch==2.13.0
fi
.venv/bin/python -m pip install --quiet -e ".[dev]"
