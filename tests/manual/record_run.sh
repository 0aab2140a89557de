#!/bin/bash
# By hand (not in CI: it runs for minutes in real time): a 2-minute recording in the simulator, the
# first minute driven by hand over the HTTP API, the second by the navigator toward the demo's room
# photo, then read back as it is by `relnwm dataset encode` and `relnwm eval trajectory`
# (docs/api.md, "Recording runs"). Prints the recording's figures.
#   tests/manual/record_run.sh [WORK_DIR]      (RELNWM_BINARY: default build-native/relnwm)
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${RELNWM_BINARY:-build-native/relnwm}
WORK=${1:-$(mktemp -d)}
mkdir -p "$WORK"
TOKEN=record-run-token-0123456789
PORT=${PORT:-18321}
cat > "$WORK/config.json" <<JSON
{"mode": "sim", "model": "$PWD/config/demo/model.safetensors", "sim": {"seed": 7},
 "token_file": "$WORK/token", "recorder": {"dir": "$WORK/recordings"}}
JSON
"$BIN" serve --config "$WORK/config.json" --port "$PORT" --token "$TOKEN" > "$WORK/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
api() { curl -sf -H "Authorization: Bearer $TOKEN" "$@"; }
for _ in $(seq 100); do api "http://127.0.0.1:$PORT/api/v1/camera.jpg" -o /dev/null && break; sleep 0.2; done
REC=$(api -X POST "http://127.0.0.1:$PORT/api/v1/recording/start" | python3 -c 'import json,sys; print(json.load(sys.stdin)["path"])')
echo "recording to $REC"
# 60 s by hand: forward, turn, forward, turn the other way (a command every 100 ms)
drive() { local end=$((SECONDS + $2)); while [ $SECONDS -lt $end ]; do
  api -X POST -H 'Content-Type: application/json' -d "$1" "http://127.0.0.1:$PORT/api/v1/drive" -o /dev/null || true; sleep 0.1; done; }
drive '{"vx": 0.4}' 15; drive '{"omega": 0.6}' 15; drive '{"vx": 0.3, "omega": -0.3}' 15; drive '{"omega": -0.6}' 15
api -X POST "http://127.0.0.1:$PORT/api/v1/drive/stop" -o /dev/null
# 60 s by the navigator toward the room photo
api -H 'Content-Type: image/png' --data-binary @tests/fixtures/room.png "http://127.0.0.1:$PORT/api/v1/goal" -o /dev/null
api -X POST "http://127.0.0.1:$PORT/api/v1/navigation/start" -o /dev/null
sleep 60
api -X POST "http://127.0.0.1:$PORT/api/v1/navigation/stop" -o /dev/null || true
api -X POST "http://127.0.0.1:$PORT/api/v1/recording/stop" > "$WORK/stopped.json"
kill $SERVER; wait $SERVER || true
trap - EXIT
python3 - "$REC" "$WORK/stopped.json" <<'PY'
import json, os, sys, collections
rec, stopped = sys.argv[1], json.load(open(sys.argv[2]))
kinds = collections.Counter(json.loads(l)["kind"] for l in open(os.path.join(rec, "relnwm_log.jsonl")))
size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(rec) for f in fs)
trajs = [d for d in os.listdir(rec) if os.path.isfile(os.path.join(rec, d, "traj_data.pkl"))]
print(f"recording: {stopped['frames']} frames, {len(trajs)} trajectories, {size / 1e6:.1f} MB; log lines {dict(kinds)}")
PY
# the server's encoder: the deterministic random ViT-S/16 of seed 0 (encoder_weights "")
"$BIN" encoder init --seed 0 --out "$WORK/encoder.safetensors" > /dev/null
time "$BIN" dataset encode --data "$REC" --weights "$WORK/encoder.safetensors" --out "$WORK/cache"
time "$BIN" eval trajectory --data "$REC" --model config/demo/model.safetensors --weights "$WORK/encoder.safetensors" \
  --split train --out "$WORK/trajectory_eval" --json "$WORK/eval.json"
python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print({k: v for k, v in d.items() if not isinstance(v, (list, dict))})' "$WORK/eval.json"
