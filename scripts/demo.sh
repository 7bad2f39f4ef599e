#!/usr/bin/env bash
# Sets up .venv and runs the main job on the sample mask shipped in the package; prints where
# the outputs went (look at overlay.png).
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh
.venv/bin/branchfilter demo -o "${1:-out/demo}"
