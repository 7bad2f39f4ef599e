#!/usr/bin/env bash
# Sets up .venv and runs every check: Rust format, lints and unit tests, Python lints, types,
# and the pytest suite (parity with scikit-image/OpenCV, properties, bad input, CLI, stubs).
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/setup.sh reference,test,train
export PYO3_PYTHON="$PWD/.venv/bin/python"

echo "==> cargo fmt --check"
cargo fmt --check
echo "==> cargo clippy"
cargo clippy --quiet --all-targets -- -D warnings
cargo clippy --quiet --features python -- -D warnings
echo "==> cargo test"
cargo test --quiet
echo "==> ruff"
.venv/bin/ruff check python tests benches scripts training
.venv/bin/ruff format --check python tests benches scripts training
echo "==> mypy"
.venv/bin/mypy
echo "==> pytest"
status=0
HYPOTHESIS_PROFILE=${HYPOTHESIS_PROFILE:-ci} .venv/bin/python -m pytest "$@" || status=$?
if [ "$status" -eq 5 ]; then
  echo "pytest collected no tests: that is a failure" >&2
  exit 1
fi
exit "$status"
