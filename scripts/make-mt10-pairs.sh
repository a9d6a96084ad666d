#!/bin/bash
# Issue #15's paired sets: the ten tasks of the multi-task policy, at the closed loop's 120²,
# expert trajectories; training seed 21 (every 2nd step), held-out dev seed 500 (every 5th: choosing
# between trained restorers) and test seed 1000 (every 5th: the final score).
#   scripts/make-mt10-pairs.sh             the XML's camera: models/data/mt10-120*
#   scripts/make-mt10-pairs.sh lerobot     LeRobot's corner2, nearer the table: models/data/mt10near-120*
set -euo pipefail
cd "$(dirname "$0")/.."
PLACEMENT=${1:-metaworld}
case $PLACEMENT in
  metaworld) P=mt10 ;;
  lerobot) P=mt10near ;;
  *) echo "usage: $0 [metaworld|lerobot]" >&2; exit 2 ;;
esac
TASKS="--task reach-v3 --task push-v3 --task pick-place-v3 --task door-open-v3 --task drawer-open-v3 --task drawer-close-v3 --task button-press-topdown-v3 --task peg-insert-side-v3 --task window-open-v3 --task window-close-v3"
SPECS="centered-square gaussian-noise:0.2 horizontal-lines:0.2 horizontal-lines:0.5 water-drops"
D=models/data
MW=(.venv/bin/crt-dataset metaworld --camera-placement "$PLACEMENT" --width 120)
[ -f $D/$P-120-clean/index.jsonl ] || "${MW[@]}" $D/$P-120-clean --seed 21 --every 2 --episodes 16 $TASKS
[ -f $D/$P-120dev-clean/index.jsonl ] || "${MW[@]}" $D/$P-120dev-clean --seed 500 --purpose dev --every 5 --episodes 3 $TASKS
[ -f $D/$P-120test-clean/index.jsonl ] || "${MW[@]}" $D/$P-120test-clean --seed 1000 --purpose test --every 5 --episodes 3 $TASKS
for spec in $SPECS; do
  name=${spec//:/_}
  [ -f $D/$P-120-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/$P-120-clean $D/$P-120-$name --corruption $spec --seed 21
  [ -f $D/$P-120dev-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/$P-120dev-clean $D/$P-120dev-$name --corruption $spec --seed 500
  [ -f $D/$P-120test-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/$P-120test-clean $D/$P-120test-$name --corruption $spec --seed 1000
done
