#!/usr/bin/env bash
# Reproduces the shipped demo encoder and world model (config/demo/): simulator data -> an encoder of
# the DINOv3 architecture trained on the training worlds' posed frames (the official DINOv3 weights
# can be neither shipped nor downloaded here) -> features -> world-model training -> evaluation.
# Every stage is resumable: run it again after an interruption and finished work is kept.
#
#   config/demo/make-demo-model.sh WORK_DIR [STAGE...]     stages: data encoder encode train arrival eval ablation sizes
#                                                           (default: data encoder encode train arrival eval)
#
# RELNWM_RANDOM_ENCODER=1 uses the deterministic random-init ViT-S/16 of seed 0 instead (the demo
# before it had a trained encoder).
# Needs a build with the simulator and the trainer (cmake --preset native && cmake --build --preset native).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
work="${1:?usage: make-demo-model.sh WORK_DIR [data|encoder|encode|train|arrival|eval|ablation|sizes ...]}"
shift || true
stages=("$@")
[ ${#stages[@]} -eq 0 ] && stages=(data encoder encode train arrival eval)
bin="${RELNWM_BIN:-$root/build-native}"
relnwm="$bin/relnwm"
[ -x "$relnwm" ] || { echo "make-demo-model: $relnwm not built (cmake --preset native && cmake --build --preset native)" >&2; exit 1; }
mkdir -p "$work"
if [ "${RELNWM_RANDOM_ENCODER:-0}" = 1 ]; then
  weights="$work/dinov3-vits16-random-seed0.safetensors"
  [ -f "$weights" ] || "$relnwm" encoder init --seed 0 --out "$weights"
else
  weights="$work/encoder.safetensors"
fi

for stage in "${stages[@]}"; do
  case "$stage" in
    data)   "$relnwm" dataset generate --worlds 60 --seed 0 --out "$work/sim-data" --no-progress ;;
    encoder) # the training split's worlds only (the test worlds stay unseen); each world's trajectories
            # share its frame (names w0003_t01), so revisits across runs are positives
            if [ "${RELNWM_RANDOM_ENCODER:-0}" != 1 ] && [ ! -f "$weights" ]; then
              resume=()
              [ -f "$work/encoder.ckpt" ] && resume=(--resume "$work/encoder.ckpt")
              "$relnwm" encoder train --data "$work/sim-data" --split train --frame-groups prefix:_t \
                --config "$here/encoder.json" --train-config "$here/encoder-train.json" \
                --encoder-id relnwm_demo_vit_s16_112 --out "$weights" --no-progress "${resume[@]}"
            fi ;;
    encode) # training sees the train split's worlds only; the test split's worlds stay unseen for eval trajectory
            "$relnwm" dataset encode --data "$work/sim-data" --split train --weights "$weights" --out "$work/sim-cache" --no-progress
            "$relnwm" dataset encode --data "$work/sim-data" --split test --weights "$weights" --out "$work/sim-test-cache" --no-progress ;;
    train)  resume=()
            [ -f "$work/model.ckpt" ] && resume=(--resume "$work/model.ckpt")
            "$relnwm" train --data "$work/sim-cache" --out "$work/model.safetensors" --config "$here/model.json" \
              --train-config "$here/train.json" --no-progress "${resume[@]}" ;;
    arrival) # the arrival decision on the calibration seed 2000 (disjoint from eval navigate's 1000, the
            # tuning seed 3000 and training): single view, look-around, geometric check
            mkdir -p "$work/eval"
            "$relnwm" eval arrival --seed 2000 --goals 120 --views 20 --model "$work/model.safetensors" --weights "$weights" \
              --config "$here/eval-navigate.json" --geometric --json "$work/eval/arrival.json" ;;
    eval)   # the reported figure: simulated time runs on by a 1 s latency per plan (eval-navigate.json), the
            # robot walking meanwhile; beside it the same episodes with the clock frozen (a diagnostic),
            # the goal-in-view diagnostic (goals in line of sight, the start facing them), and the demo
            # default: the shipped trained encoder recognizing (its own arrival threshold)
            for run in fixed frozen in-view recognition; do
              out="$work/eval/navigate.json"
              cfg="$here/eval-navigate.json"
              extra=(--clock fixed)
              [ "$run" = frozen ] && out="$work/eval/navigate-frozen.json" && extra=(--clock frozen)
              [ "$run" = in-view ] && out="$work/eval/navigate-in-view.json" && extra=(--clock fixed --goal-in-view)
              [ "$run" = recognition ] && out="$work/eval/navigate-recognition.json" && cfg="$here/eval-navigate-recognition.json" \
                && extra=(--clock fixed --recognition-weights "$here/encoder.safetensors")
              "$relnwm" eval navigate --seed 1000 --episodes 50 --model "$work/model.safetensors" --weights "$weights" \
                --config "$cfg" "${extra[@]}" --json "$out" --no-progress
            done ;;
    ablation)  # the paper's Table 3 on simulator data: the same recipe for the full model and both baselines
            for variant in full concat cnn; do
              cfg="$here/model.json"
              [ "$variant" = concat ] && cfg="$here/model-concat.json"
              [ "$variant" = cnn ] && cfg="$here/model-cnn.json"
              out="$work/ablation/$variant.safetensors"
              mkdir -p "$work/ablation"
              if [ ! -f "$out" ]; then
                resume=()
                [ -f "$work/ablation/$variant.ckpt" ] && resume=(--resume "$work/ablation/$variant.ckpt")
                "$relnwm" train --data "$work/sim-cache" --out "$out" --config "$cfg" \
                  --train-config "$here/train-ablation.json" --no-progress "${resume[@]}"
              fi
              "$relnwm" eval trajectory --data "$work/sim-data" --split test --cache "$work/sim-test-cache" \
                --model "$out" --out "$work/ablation/eval-$variant" --no-progress
            done ;;
    sizes)  # docs/design/world-model.md §Size: the other sizes with the ablation's recipe (the default
            # size is the ablation's full run); the validation 8-step cosine each reaches
            mkdir -p "$work/sizes"
            for cfg in "$here"/sizes/*.json; do
              name="$(basename "$cfg" .json)"
              out="$work/sizes/$name.safetensors"
              if [ ! -f "$out" ]; then
                resume=()
                [ -f "$work/sizes/$name.ckpt" ] && resume=(--resume "$work/sizes/$name.ckpt")
                "$relnwm" train --data "$work/sim-cache" --out "$out" --config "$cfg" \
                  --train-config "$here/train-ablation.json" --no-progress "${resume[@]}"
              fi
            done
            for h in "$work/ablation/full.history.csv" "$work"/sizes/*.history.csv; do
              [ -f "$h" ] && echo "sizes: $(basename "$h" .history.csv) $(tail -1 "$h")  (step,train_loss,val_loss,val_cos8,lr)"
            done ;;
    *) echo "make-demo-model: unknown stage '$stage' (data, encoder, encode, train, arrival, eval, ablation, sizes)" >&2; exit 2 ;;
  esac
done
