#!/usr/bin/env bash
# The Meta-World pixel policy with CrtRestoreStep inside it (restoration in the policy's process)
# against the same policy behind crt-node (restoration on the bus): same dev scenes, same corruption
# draws, same step cap. Dev seed 500 only (the test protocol's scenes are not touched).
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=results/lerobot-step
PORT=${PORT:-17790}
INSERTED=${INSERTED:-/tmp/metaworld-pixel-with-crt}
COMMON=(--task button-press-topdown-v3 --task handle-press-v3 --task coffee-button-v3 --episodes 10 --seed 500
        --corruption-seed 0 --max-steps 150 --size 120 --camera corner2 --zenoh-port "$PORT" --no-progress)

rm -rf "$INSERTED"
.venv/bin/crt-lerobot insert --policy.path sim-bridge/checkpoints/metaworld-pixel --model models/metaworld.onnx \
  --out "$INSERTED"
# Bus: corrupt-node -> crt-node -> crt-vla (plain policy).
.venv/bin/crt-eval "${COMMON[@]}" --conditions horizontal-lines:0.5+crt,gaussian-noise:0.2+crt \
  --policy.path sim-bridge/checkpoints/metaworld-pixel --out "$OUT/bus"
# In-process: corrupt-node -> crt-vla (the policy with CrtRestoreStep); no crt-node.
.venv/bin/crt-eval "${COMMON[@]}" --conditions horizontal-lines:0.5,gaussian-noise:0.2 \
  --policy.path "$INSERTED" --out "$OUT/in-process"
.venv/bin/python -m crt_bridge.eval.compare "$OUT/bus" "$OUT/in-process" > "$OUT/comparison.md"
cat "$OUT/comparison.md"
