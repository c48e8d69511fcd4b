#!/usr/bin/env bash
# Install, then run the main job: a demo flight on the shipped weights.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/armor-mav demo "$@"
