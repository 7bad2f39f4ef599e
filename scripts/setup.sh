#!/usr/bin/env bash
# Creates .venv at the repository root (if missing) and builds and installs branchfilter into it
# in release mode. Usage: scripts/setup.sh [EXTRAS]   e.g. scripts/setup.sh reference,test,train
# The "train" extra also installs the training package (training/, import name branchseg, torch).
# Each step prints one line; its full log is shown only when it fails. A step whose inputs have
# not changed since it last succeeded (a hash in .venv/.setup-*) is skipped.
set -euo pipefail
cd "$(dirname "$0")/.."

extras=${1:-}
python=${PYTHON:-python3}
export VIRTUAL_ENV="$PWD/.venv" PIP_DISABLE_PIP_VERSION_CHECK=1
log=$(mktemp)
trap 'rm -f "$log"' EXIT

# step NAME STAMP-INPUTS -- COMMAND...: run COMMAND quietly unless .venv/.setup-NAME holds the
# hash of STAMP-INPUTS (file contents and words).
step() {
  local name=$1 description=$2 inputs=$3
  shift 4
  local stamp=".venv/.setup-$name" hash
  hash=$( (echo "$inputs"; for f in $inputs; do if [ -f "$f" ]; then cat "$f"; fi; done) | sha256sum | cut -c1-16)
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ]; then
    echo "==> $description: up to date"
    return
  fi
  echo "==> $description"
  if ! "$@" >"$log" 2>&1; then
    cat "$log" >&2
    echo "setup: '$description' failed (its log is above)" >&2
    exit 1
  fi
  echo "$hash" >"$stamp"
}

if [ ! -x .venv/bin/python ]; then
  echo "==> creating .venv with $($python --version)"
  "$python" -m venv .venv
fi
packages=(maturin numpy opencv-contrib-python-headless onnxruntime)
if [[ ",$extras," == *",reference,"* ]]; then packages+=(scikit-image); fi
if [[ ",$extras," == *",test,"* ]]; then packages+=(pytest pytest-timeout hypothesis mypy ruff); fi
if [[ ",$extras," == *",test,"* ]]; then packages+=(ziglang auditwheel); fi
if [[ ",$extras," == *",test,"* || ",$extras," == *",ray,"* ]]; then packages+=("ray[data]" pyarrow); fi
if [[ ",$extras," == *",test,"* ]]; then packages+=(skan sknw networkx pandas); fi
pip=(.venv/bin/python -m pip install --quiet --constraint constraints.txt)
step "packages-${extras:-none}" "installing ${packages[*]} (versions from constraints.txt)" \
  "constraints.txt ${packages[*]}" -- "${pip[@]}" "${packages[@]}"
if [[ ",$extras," == *",train,"* ]]; then
  # torch from PyPI is a CUDA build of several GB: pinned, so pip's cache serves later runs.
  step train "installing the training package (training/, torch)" \
    "constraints.txt training/pyproject.toml" -- "${pip[@]}" --editable training
fi
sources="Cargo.toml Cargo.lock pyproject.toml $(find rust/src -name '*.rs' | sort | tr '\n' ' ')"
if ! .venv/bin/python -c 'import branchfilter._core' 2>/dev/null; then rm -f .venv/.setup-build; fi
step build "building the Rust extension (release)" "$sources" -- \
  .venv/bin/maturin develop --release --quiet
