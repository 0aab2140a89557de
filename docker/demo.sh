#!/usr/bin/env bash
# Installs every dependency, builds, and runs the main job: the onboard server on the embedded
# simulator (config/default.json) with the shipped demo world model. Open the URL it prints
# (http://127.0.0.1:8080/#token=...) in a browser. Extra arguments go to `relnwm serve`
# (e.g. --port 9000, --bind 0.0.0.0 in a container). Ctrl-C stops it (the robot is halted first).
# The encoder is the deterministic random ViT-S/16 the demo model was trained on (the official
# DINOv3 weights can be neither shipped nor downloaded here); see README, "Official DINOv3 weights".
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash docker/install-deps.sh
cmake --preset default
cmake --build --preset default --target relnwm

exec ./build/relnwm serve --config config/default.json "$@"
