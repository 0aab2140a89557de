#!/usr/bin/env bash
# Installs every dependency relnwm needs to build, test and run on Debian 12 (bookworm).
# Used by the README commands, .ci/run and docker/Dockerfile alike. Idempotent: when everything is
# already present it returns in about a second without touching the network.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"

packages=(
  # toolchain
  build-essential cmake ninja-build pkg-config git ca-certificates
  ccache                              # rebuilds of every build dir (CI, the arm64 cross build)
  clang libclang-rt-14-dev            # libFuzzer target, sanitizers
  # engine
  libeigen3-dev nlohmann-json3-dev
  # images and cameras (kept at the boundary, never inside engine/); the GStreamer plugins that
  # OpenCV's gst: camera pipelines need (appsink, videoconvert, v4l2src, rtspsrc, jpeg)
  libopencv-dev gstreamer1.0-plugins-base gstreamer1.0-plugins-good
  # trainer and the libtorch reference; openblas makes Debian's libtorch 20x faster
  libtorch-dev libopenblas0-pthread
  # server
  libboost-dev libssl-dev
  # simulator: MuJoCo rendered headless through OSMesa
  libmujoco-dev libosmesa6-dev
  # robot I/O
  cyclonedds-dev cyclonedds-tools
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-numpy
  chromium
)
# Node.js and npm for the browser tests: Debian's, unless the machine already has a Node.js with npm.
command -v npm >/dev/null 2>&1 || packages+=(nodejs npm)

# shellcheck source=docker/apt-missing.sh
source "$here/apt-missing.sh"
apt_install_missing install-deps "${packages[@]}"

# npm packages for the browser tests (playwright-core drives Debian's chromium; it never downloads a
# browser). Installed into tests/web/node_modules from the committed lock file, again whenever the
# lock file is newer than what is installed.
web="$root/tests/web"
if [ -f "$web/package-lock.json" ] &&
   { [ ! -d "$web/node_modules" ] || [ "$web/package-lock.json" -nt "$web/node_modules" ]; }; then
  echo "install-deps: installing npm packages for tests/web"
  npm ci --prefix "$web" --no-audit --no-fund --loglevel=error
  touch "$web/node_modules"
else
  echo "install-deps: npm packages for tests/web present"
fi
