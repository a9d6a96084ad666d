#!/usr/bin/env bash
# Action fidelity of the shipped LIBERO CRT for the third LIBERO policy (libero10-3task-chunk10-s2),
# measured before its test table (results/libero3-chunk10-s2-test/) was read, so that the proxy
# study there is a prediction. The frames, the CRT and the probe are those of
# ../action-fidelity-libero/ (the LIBERO demo test sets: init states 35-49 of seed 1000, the
# policy's three tasks); only the policy differs, and only the unrestored input and the shipped CRT
# are scored, the two the loop runs.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_WAIT_POLICY=PASSIVE
data=()
for spec in centered-square gaussian-noise_0.2 horizontal-lines_0.5 horizontal-lines_0.2 water-drops; do
  data+=(--data "models/data/libero-demo-128test-$spec")
done
.venv/bin/crt-eval-restore "${data[@]}" --split all --baselines identity \
  --task libero_10/1 --task libero_10/5 --task libero_10/7 \
  --model crt=models/libero.onnx --policy sim-bridge/checkpoints/libero10-3task-chunk10-s2 \
  --json results/action-fidelity-libero-s2/fidelity.json | grep -v "Loading weights" > results/action-fidelity-libero-s2/tables.md
