#!/usr/bin/env bash
# Builds the wheel that installs without a compiler: one file for CPython 3.10 and later (abi3)
# on any Linux x86_64 with glibc 2.17 or later (manylinux2014), linked by zig (the ziglang
# package), so the build machine's newer glibc does not leak into it.
# Usage: scripts/wheel.sh [OUTDIR]   (default dist/; prints the wheel's path last)
set -euo pipefail
cd "$(dirname "$0")/.."

out=${1:-dist}
if [ ! -x .venv/bin/python ]; then scripts/setup.sh; fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --constraint constraints.txt \
  maturin ziglang
mkdir -p "$out"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
echo "==> building the abi3 manylinux2014 wheel (release, zig)" >&2
if ! PATH="$PWD/.venv/bin:$PATH" PYO3_PYTHON="$PWD/.venv/bin/python" .venv/bin/maturin build \
  --release --zig --compatibility manylinux2014 --out "$out" >"$log" 2>&1; then
  cat "$log" >&2
  echo "wheel: the build failed (its log is above)" >&2
  exit 1
fi
grep -o '[^ ]*\.whl' "$log" | tail -1
