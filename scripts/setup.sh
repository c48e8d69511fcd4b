#!/usr/bin/env bash
# Create .venv (if needed) and install armor-mav with its test tools. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
# torch==2.13.0 is pinned in pyproject.toml: its CPU wheel is what these machines carry.
.venv/bin/python -m pip install --quiet -e ".[dev]"
