#!/bin/bash
# Dev-scene check of one crt_pixel_mt snapshot (issue #14): each task x 10 scenes of dev seed 500,
# clean frames, 200-step cap.
#   scripts/mt-dev.sh RUN EPOCH [TASK...]
# CAMERA_PLACEMENT=lerobot in the environment stands the camera where the run's demonstrations had it
# (crt-vla-collect --camera-placement). CRT_ZENOH_PORT=N (crt-eval's) runs it beside another check.
# RUN is a training folder under runs/vla/: crt-vla-train's (its epochs/EPOCH snapshot is checked) or
# lerobot-train's (EPOCH names its checkpoints/EPOCH, e.g. 004000, labelled LEROBOT_LABEL); the tasks default
# to the twelve of runs/vla/mt12-policy: the ten of the first run, then coffee-pull and
# coffee-push. Results in runs/vla/RUN-dev/EPOCH/.
set -euo pipefail
cd "$(dirname "$0")/.."
run=$1
epoch=$2
shift 2
names=("$@")
if [ ${#names[@]} -eq 0 ]; then
  names=(reach-v3 push-v3 pick-place-v3 door-open-v3 drawer-open-v3 drawer-close-v3
    button-press-topdown-v3 peg-insert-side-v3 window-open-v3 window-close-v3 coffee-pull-v3 coffee-push-v3)
fi
tasks=()
for task in "${names[@]}"; do
  tasks+=(--task "$task")
done
policy="runs/vla/$run/epochs/$epoch"
label=crt_pixel_mt
if [ ! -d "$policy" ] && [ -d "runs/vla/$run/checkpoints/$epoch/pretrained_model" ]; then
  policy="runs/vla/$run/checkpoints/$epoch/pretrained_model"
  label=${LEROBOT_LABEL:-act}
fi
out="runs/vla/$run-dev"
mkdir -p "$out"
nice -n 5 .venv/bin/crt-eval "${tasks[@]}" --seed 500 --episodes 10 --conditions clean --max-steps 200 --size 120 \
  --camera-placement "${CAMERA_PLACEMENT:-metaworld}" --policy.path "$policy" --label "$label" --out "$out/$epoch" \
  --no-progress > "$out/$epoch.log" 2>&1
