#!/usr/bin/env bash
# Installs every dependency, builds, and runs the main job: encodes the bundled room photo with the
# DINOv3 ViT-S/16 encoder. Uses the official weights when RELNWM_ENCODER_WEIGHTS points at them;
# otherwise the deterministic random weights the project makes itself (not a trained model).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash docker/install-deps.sh
cmake --preset default
cmake --build --preset default --target relnwm

weights="${RELNWM_ENCODER_WEIGHTS:-}"
if [ -z "$weights" ]; then
  weights=build/dinov3-vits16-random-seed0.safetensors
  [ -f "$weights" ] || ./build/relnwm encoder init --seed 0 --out "$weights"
  echo "demo: using random encoder weights ($weights); set RELNWM_ENCODER_WEIGHTS to the official model.safetensors"
fi
./build/relnwm encode tests/fixtures/room.png --weights "$weights" --pool 2 --out build/room-features.safetensors "$@"
