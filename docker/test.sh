#!/usr/bin/env bash
# Installs every dependency, builds, and runs all tests: the libFuzzer targets (safetensors, pickle,
# image probe, multipart, client JSON) for a fixed 15-30 s each
# (clang, ASan + UBSan), then ctest over every GoogleTest suite (unit, integration, libtorch
# parity) of the warnings-as-errors build. The README's test command; .ci/run calls exactly this.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash docker/install-deps.sh

if command -v clang++ >/dev/null 2>&1; then
  cmake --preset fuzz
  cmake --build --preset fuzz
  ctest --preset fuzz
else
  echo "test.sh: clang++ not found, fuzz target skipped"
fi

cmake --preset ci
cmake --build --preset ci
ctest --preset ci

# the kernels the benchmarks run: on a CPU with AVX-512 the engine's tests again, built for it
# (-march=native: the AVX-512 micro-kernel, and the bf16 one where the CPU has AVX512-BF16)
if grep -qw avx512f /proc/cpuinfo; then
  cmake --preset native-engine
  cmake --build --preset native-engine
  ctest --preset native-engine
else
  echo "test.sh: no AVX-512 on this CPU, the native engine build skipped"
fi

# aarch64 (the G1's Jetson): the engine and robot I/O cross built, their tests under qemu-user
bash docker/test-arm64.sh --quick
