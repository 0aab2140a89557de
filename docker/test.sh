#!/usr/bin/env bash
# Installs every dependency, builds, and runs all tests: ctest over the GoogleTest suites (unit,
# integration, libtorch parity), then the safetensors fuzzer for a fixed 30 s. The README's test
# command; .ci/run calls exactly this.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash docker/install-deps.sh
preset=ci
cmake --preset "$preset"
cmake --build --preset "$preset"
ctest --preset "$preset"

if command -v clang++ >/dev/null 2>&1; then
  cmake --preset fuzz
  cmake --build --preset fuzz
  ctest --preset fuzz
else
  echo "test.sh: clang++ not found, fuzz target skipped"
fi
