#!/usr/bin/env bash
# The +crt conditions again with the 128-px Meta-World CRT (models/metaworld-128.onnx), once with
# restoration on every frame and once through crt-node's detect gate
# (models/detector-metaworld.onnx), on episodes 0-3 of each task of results/metaworld (same seed,
# same episode ids: one crt-eval per task, each on its own loopback bus).
#
# MODEL and OUT rerun it with another generator, e.g. the shipped mask-gated one:
#   MODEL=models/metaworld.onnx OUT=results/metaworld-gated-crt results/metaworld-crt128/run.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/metaworld-crt128}
MODEL=${MODEL:-models/metaworld-128.onnx}
mkdir -p "$OUT"
EPISODES=${EPISODES:-4}
CONDITIONS=clean+crt,centered-square+crt,gaussian-noise:0.2+crt,horizontal-lines:0.5+crt,horizontal-lines:0.2+crt,water-drops+crt
export HF_HUB_OFFLINE=1 OMP_WAIT_POLICY=PASSIVE
port=17811
pids=()
for gate in ${GATES:-always detect}; do
  for task in button-press-topdown-v3 handle-press-v3 coffee-button-v3; do
    .venv/bin/crt-eval --task "$task" --episodes "$EPISODES" --seed 0 --size 120 --max-steps 150 \
      --policy.path sim-bridge/checkpoints/metaworld-pixel --model "$MODEL" \
      --gate "$gate" --conditions "$CONDITIONS" --zenoh-port "$port" --no-progress --resume \
      --out "$OUT/$gate/$task" > "$OUT/$gate-$task.log" 2>&1 &
    pids+=($!)
    port=$((port + 1))
  done
done
wait "${pids[@]}"
for gate in ${GATES:-always detect}; do
  .venv/bin/crt-eval --merge "$OUT/$gate/button-press-topdown-v3" "$OUT/$gate/handle-press-v3" \
    "$OUT/$gate/coffee-button-v3" --out "$OUT/$gate"
done
