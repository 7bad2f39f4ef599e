#!/usr/bin/env bash
# Sets up .venv and runs the main job: the segmentation model shipped in the package, then the
# filter, on the shipped RGB sample frame; prints where the outputs went (look at the overlay).
# Usage: scripts/run.sh [OUTDIR]   (default out/run)
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh
sample=$(.venv/bin/python -c \
  'from importlib.resources import files; print(files("branchfilter") / "data" / "sample_rgb.png")')
.venv/bin/branchfilter run "$sample" -o "${1:-out/run}"
