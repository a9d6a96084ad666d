#!/usr/bin/env bash
# The main job on the embedded default: the whole graph on one loopback Zenoh session, closed loop.
#
#   sim bridge -robot/cam/raw-> corrupt-node -robot/cam/corrupted-> crt-node -robot/cam/restored-> crt-vla
#       ^------------------------------------ robot/action ------------------------------------------'
#
# A small crt-eval: the shipped CRT (models/metaworld.onnx), the ten-task policy trained here
# (sim-bridge/checkpoints/metaworld-mt10near), with the camera where both learnt it (LeRobot's
# corner2 placement), a few Meta-World episodes under every condition of the paper's Table I (clean;
# each of the five corruptions without and with restoration; clean with restoration). It starts the
# nodes that are not running, reconfigures corrupt-node at run time, prints the table and the
# per-hop latency, and leaves everything in $OUT. A few minutes here; the protocol runs are in
# results/metaworld-mt10near-*/.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
OUT=${OUT:-runs/pipeline}
TASKS=${TASKS:-button-press-topdown-v3}
EPISODES=${EPISODES:-2}
PORT=${CRT_ZENOH_PORT:-7447}
# The nodes run from the release build (crt_bridge.binaries; CRT_BIN_DIR overrides).
export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1} OMP_WAIT_POLICY=PASSIVE

task_args=()
for task in $TASKS; do task_args+=(--task "$task"); done
rm -f "$OUT/results.json"
exec "$VENV/bin/crt-eval" "${task_args[@]}" --episodes "$EPISODES" --seed 0 --size 120 --max-steps 200 \
  --policy.path sim-bridge/checkpoints/metaworld-mt10near --label crt_pixel_mt --camera-placement lerobot \
  --model models/metaworld.onnx \
  --zenoh-port "$PORT" --out "$OUT" "$@"
