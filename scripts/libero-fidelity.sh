#!/usr/bin/env bash
# Action fidelity of LIBERO restorers for a LIBERO policy that reads both cameras: each step's
# agentview and wrist frames, corrupted and restored together, as in the loop. Frames: the LIBERO
# demo test sets (scripts/make-libero-pairs.sh; init states 35-49 of seed 1000, which neither the
# CRT nor the policies trained on), the policies' three tasks only. Nothing is selected on it.
#
#   scripts/libero-fidelity.sh POLICY OUT_DIR [crt-eval-restore flags: --baselines, --model ...]
#
# writes OUT_DIR/fidelity.json and OUT_DIR/tables.md.
set -euo pipefail
cd "$(dirname "$0")/.."
policy=${1:?a LIBERO policy folder}
out=${2:?an output folder}
shift 2
mkdir -p "$out"
export OMP_WAIT_POLICY=PASSIVE
data=()
for spec in centered-square gaussian-noise_0.2 horizontal-lines_0.5 horizontal-lines_0.2 water-drops; do
  data+=(--data "models/data/libero-demo-128test-$spec")
done
.venv/bin/crt-eval-restore "${data[@]}" --split all --task libero_10/1 --task libero_10/5 --task libero_10/7 \
  --policy "$policy" --json "$out/fidelity.json" "$@" | grep -v "Loading weights" > "$out/tables.md"
