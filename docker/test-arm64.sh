#!/usr/bin/env bash
# Cross builds relnwm for aarch64 (the G1's Jetson Orin NX: Armv8.2-A, NEON) with Debian's cross
# toolchain and runs the tests under qemu-user, with the same tolerances as on x86 (docs/design/arm64.md).
#
#   docker/test-arm64.sh           engine, robot I/O and server with every test they have, and the
#                                  Debian package (build-arm64/relnwm_<version>_arm64.deb)
#   docker/test-arm64.sh --quick   the engine and robot I/O tests only (what .ci/run runs)
#
# The arm64 libraries come from Debian 12's own arm64 packages, unpacked into a tree of their own
# (RELNWM_ARM64_SYSROOT, default ~/.cache/relnwm/arm64-sysroot, ~1.3 GB, made once by mmdebstrap):
# installing them through multiarch instead (dpkg --add-architecture arm64) is refused for this set,
# since apt would remove the amd64 OpenCV and libtorch to make room for arm64 OpenCV's dependencies.
# The simulator and the trainer are off (MuJoCo and libtorch are x86 build-time tools here).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

quick=0
[ "${1:-}" = "--quick" ] && quick=1

# shellcheck source=docker/apt-missing.sh
source docker/apt-missing.sh
apt_install_missing test-arm64 crossbuild-essential-arm64 qemu-user mmdebstrap cmake ninja-build cyclonedds-tools

sysroot="${RELNWM_ARM64_SYSROOT:-$HOME/.cache/relnwm/arm64-sysroot}"
packages=(libc6-dev libstdc++-12-dev libgomp1 libeigen3-dev nlohmann-json3-dev libopencv-dev libboost-dev libssl-dev
          cyclonedds-dev libgtest-dev libgmock-dev gstreamer1.0-plugins-base)
stamp="$sysroot/.relnwm-packages"
if [ "$(cat "$stamp" 2>/dev/null)" != "${packages[*]}" ]; then
  echo "test-arm64: unpacking Debian 12's arm64 packages into $sysroot"
  rm -rf "$sysroot"
  mkdir -p "$(dirname "$sysroot")"
  packs="$(IFS=,; echo "${packages[*]}")"
  mmdebstrap --quiet --arch=arm64 --variant=extract --include="$packs" bookworm "$sysroot" http://deb.debian.org/debian
  # extract runs no maintainer scripts: make the links update-alternatives would (the reference
  # BLAS and LAPACK that OpenCV's armadillo and arpack link against)
  lib="$sysroot/usr/lib/aarch64-linux-gnu"
  ln -sf blas/libblas.so.3 "$lib/libblas.so.3"
  ln -sf lapack/liblapack.so.3 "$lib/liblapack.so.3"
  echo "${packages[*]}" > "$stamp"
fi

cmake --preset arm64 -DRELNWM_ARM64_SYSROOT="$sysroot"
# GStreamer scans its plugins in a helper process it execs; under qemu-user that exec fails (no
# binfmt here), so it scans in-process
export GST_REGISTRY_FORK=no
if [ $quick = 1 ]; then
  cmake --build --preset arm64 --target engine_tests robot_tests
  # the reduced-precision plan acceptance (ReducedPrecisionPlan) plans 17 times with the demo model:
  # minutes per plan under emulation, so it runs on aarch64 hardware (docs/design/precision.md);
  # the fp16 kernel's own tests (products, rollouts) run here
  ctest --preset arm64 -L '^(engine_tests|robot_tests)$' -E 'ReducedPrecisionPlan'
else
  cmake --build --preset arm64
  # the benchmark commands' tests time real work (a GEMM ceiling, whole plans), and the
  # reduced-precision plan acceptance plans 17 times: minutes per plan under emulation
  ctest --preset arm64 -E '^cli\.Cli\.Bench|ReducedPrecisionPlan'
  # the Debian package for the robot (docs/robot.md §Installing)
  (cd build-arm64 && cpack -G DEB)
fi
