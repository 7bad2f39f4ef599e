#!/usr/bin/env bash
# Creates .venv at the repository root (if missing) and builds and installs branchfilter into it
# in release mode. Usage: scripts/setup.sh [EXTRAS]   e.g. scripts/setup.sh reference,test,train
# The "train" extra also installs the training package (training/, import name branchseg, torch).
set -euo pipefail
cd "$(dirname "$0")/.."

extras=${1:-}
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "==> creating .venv with $($python --version)"
  "$python" -m venv .venv
fi
export VIRTUAL_ENV="$PWD/.venv" PIP_DISABLE_PIP_VERSION_CHECK=1
packages=(maturin numpy opencv-contrib-python-headless onnxruntime)
if [[ ",$extras," == *",reference,"* ]]; then packages+=(scikit-image); fi
if [[ ",$extras," == *",test,"* ]]; then packages+=(pytest hypothesis mypy ruff); fi
echo "==> installing ${packages[*]} (versions from constraints.txt)"
.venv/bin/python -m pip install --quiet --constraint constraints.txt "${packages[@]}"
if [[ ",$extras," == *",train,"* ]]; then
  # torch from PyPI is a CUDA build of several GB: pinned, so pip's cache serves later runs.
  echo "==> installing the training package (training/, torch; versions from constraints.txt)"
  .venv/bin/python -m pip install --quiet --constraint constraints.txt --editable training
fi
echo "==> building the Rust extension (release)"
.venv/bin/maturin develop --release --quiet
