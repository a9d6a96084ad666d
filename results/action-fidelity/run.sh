#!/usr/bin/env bash
# Action fidelity of the shipped Meta-World CRT and the classical baselines for the pixel policy, on
# expert frames at dev scene seed 500 (no training used it): 120² corner2, every 4th frame of 3
# successful expert episodes per task. ~3 min here. Writes runs/fidelity/ (data) and this folder.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-runs/fidelity}
export OMP_WAIT_POLICY=PASSIVE
SPECS=(centered-square gaussian-noise:0.2 horizontal-lines:0.5 horizontal-lines:0.2 water-drops)
[[ -f $OUT/clean/index.jsonl ]] || .venv/bin/crt-dataset metaworld "$OUT/clean" --task button-press-topdown-v3 \
  --task handle-press-v3 --task coffee-button-v3 --episodes 3 --seed 500 --width 120 --every 4
data=()
for spec in "${SPECS[@]}"; do
  set_dir="$OUT/${spec//:/_}"
  [[ -f $set_dir/pairs.jsonl ]] || .venv/bin/crt-dataset pair "$OUT/clean" "$set_dir" --corruption "$spec" --seed 500
  data+=(--data "$set_dir")
done
.venv/bin/crt-eval-restore "${data[@]}" --split all --baselines identity,median,nlm,telea \
  --model crt=models/metaworld.onnx --policy sim-bridge/checkpoints/metaworld-pixel \
  --json results/action-fidelity/fidelity.json | grep -v "Loading weights" > results/action-fidelity/tables.md
