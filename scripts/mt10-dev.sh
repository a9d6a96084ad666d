#!/bin/bash
# Dev-scene check of one crt_pixel_mt snapshot (issue #14): the ten tasks x 10 scenes of dev seed
# 500, clean frames, 200-step cap. Usage: scripts/mt10-dev.sh EPOCH (a folder of
# runs/vla/mt10-policy/epochs/); results in runs/vla/mt10-dev/EPOCH/.
set -euo pipefail
cd "$(dirname "$0")/.."
epoch=$1
tasks=()
for task in reach-v3 push-v3 pick-place-v3 door-open-v3 drawer-open-v3 drawer-close-v3 \
    button-press-topdown-v3 peg-insert-side-v3 window-open-v3 window-close-v3; do
  tasks+=(--task "$task")
done
mkdir -p runs/vla/mt10-dev
nice -n 5 .venv/bin/crt-eval "${tasks[@]}" --seed 500 --episodes 10 --conditions clean --max-steps 200 --size 120 \
  --policy.path "runs/vla/mt10-policy/epochs/$epoch" --label crt_pixel_mt --out "runs/vla/mt10-dev/$epoch" \
  --no-progress > "runs/vla/mt10-dev/$epoch.log" 2>&1
