#!/usr/bin/env bash
# The committed Meta-World run: 3 tasks x 10 episodes x 12 conditions (clean, clean+crt, the paper's
# five corruptions without and with the CRT), seed 0, 120x120 corner2 (the shipped CRT's window and
# the policy's input), one crt-eval per task in parallel, each on its own loopback bus, then merged.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=results/metaworld
EPISODES=${EPISODES:-10}
MAX_STEPS=${MAX_STEPS:-150}
export HF_HUB_OFFLINE=1 OMP_WAIT_POLICY=PASSIVE
port=17701
pids=()
for task in button-press-topdown-v3 handle-press-v3 coffee-button-v3; do
  .venv/bin/crt-eval --task "$task" --episodes "$EPISODES" --seed 0 --size 120 --max-steps "$MAX_STEPS" \
    --policy.path sim-bridge/checkpoints/metaworld-pixel --model models/metaworld-480crop.onnx \
    --zenoh-port "$port" --frames-step 15 --no-progress --resume --out "$OUT/runs/$task" > "$OUT/runs-$task.log" 2>&1 &
  pids+=($!)
  port=$((port + 1))
done
wait "${pids[@]}"
.venv/bin/crt-eval --merge "$OUT"/runs/button-press-topdown-v3 "$OUT"/runs/handle-press-v3 "$OUT"/runs/coffee-button-v3 --out "$OUT"
