#!/usr/bin/env bash
# The project's test command (README.md, "Testing"): format, lints, then every test in the workspace.
# Python clients for the black-box tests are installed into .venv by tests/python/setup_venv.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
DEPTHPILOT_PYTHON=$(tests/python/setup_venv.sh)
export DEPTHPILOT_PYTHON
# The real ArduSub firmware (SITL) next to the checkout, when present: tests/ardusub_sitl.rs flies
# it; without it those tests say they were skipped.
if [[ -f ../shared/ardusub-sitl/run.sh ]]; then
  DEPTHPILOT_ARDUSUB=$(pwd)/../shared/ardusub-sitl/run.sh
  export DEPTHPILOT_ARDUSUB
fi
cargo test --workspace --all-targets
# libFuzzer targets (fuzz/): every committed input (seeds, regression inputs and the minimised
# corpus of past fuzzing) once each. Fuzzing itself is scripts/fuzz.sh with a time budget.
./scripts/fuzz.sh --replay
