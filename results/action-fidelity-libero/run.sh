#!/usr/bin/env bash
# Action fidelity of the shipped LIBERO CRT and the classical baselines for the chunked LIBERO
# policy, which reads both cameras: each step's agentview and wrist frames, corrupted and restored
# together, as in the loop. Frames: the LIBERO demo test sets (scripts/make-libero-pairs.sh; init
# states 35-49 of seed 1000, which neither the CRT nor the policy trained on), the policy's three
# tasks only. Nothing is selected on it.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_WAIT_POLICY=PASSIVE
data=()
for spec in centered-square gaussian-noise_0.2 horizontal-lines_0.5 horizontal-lines_0.2 water-drops; do
  data+=(--data "models/data/libero-demo-128test-$spec")
done
.venv/bin/crt-eval-restore "${data[@]}" --split all --baselines identity,median,nlm,telea \
  --task libero_10/1 --task libero_10/5 --task libero_10/7 \
  --model crt=models/libero.onnx --model vit=models/libero-demo-vit.onnx --policy sim-bridge/checkpoints/libero10-3task-chunk10 \
  --json results/action-fidelity-libero/fidelity.json | grep -v "Loading weights" > results/action-fidelity-libero/tables.md
