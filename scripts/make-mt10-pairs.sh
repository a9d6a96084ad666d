#!/bin/bash
# Issue #15's paired sets: the ten tasks of the multi-task policy, at the closed loop's 120²,
# expert trajectories; training seed 21 (every 2nd step), held-out dev seed 500 (every 5th: choosing
# between trained restorers) and test seed 1000 (every 5th: the final score).
set -euo pipefail
cd "$(dirname "$0")/.."
TASKS="--task reach-v3 --task push-v3 --task pick-place-v3 --task door-open-v3 --task drawer-open-v3 --task drawer-close-v3 --task button-press-topdown-v3 --task peg-insert-side-v3 --task window-open-v3 --task window-close-v3"
SPECS="centered-square gaussian-noise:0.2 horizontal-lines:0.2 horizontal-lines:0.5 water-drops"
D=models/data
[ -f $D/mt10-120-clean/index.jsonl ] || .venv/bin/crt-dataset metaworld $D/mt10-120-clean --seed 21 --width 120 --every 2 --episodes 16 $TASKS
[ -f $D/mt10-120dev-clean/index.jsonl ] || .venv/bin/crt-dataset metaworld $D/mt10-120dev-clean --seed 500 --purpose dev --width 120 --every 5 --episodes 3 $TASKS
[ -f $D/mt10-120test-clean/index.jsonl ] || .venv/bin/crt-dataset metaworld $D/mt10-120test-clean --seed 1000 --purpose test --width 120 --every 5 --episodes 3 $TASKS
for spec in $SPECS; do
  name=${spec//:/_}
  [ -f $D/mt10-120-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/mt10-120-clean $D/mt10-120-$name --corruption $spec --seed 21
  [ -f $D/mt10-120dev-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/mt10-120dev-clean $D/mt10-120dev-$name --corruption $spec --seed 500
  [ -f $D/mt10-120test-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/mt10-120test-clean $D/mt10-120test-$name --corruption $spec --seed 1000
done
