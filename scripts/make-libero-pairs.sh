#!/bin/bash
# The LIBERO CRT's paired sets (issues #15, #16): task demonstrations by the scripted expert on all
# ten LIBERO-10 tasks, both cameras at the closed loop's 128² in its fast render. Training: init
# states 0-29 (seed 21, every 4th step); dev: init states 30-34 (seed 500, every 8th: choosing
# between restorers); test: init states 35-49 (seed 1000, every 8th: the final score). No scene is
# in two sets. Resumable: each clean set is written to OUT.partial and renamed when whole, so a
# finished set is skipped and an interrupted one is made again.
#   scripts/make-libero-pairs.sh            models/data/libero-demo-128{,dev,test}-*
set -euo pipefail
cd "$(dirname "$0")/.."
SPECS="centered-square gaussian-noise:0.2 horizontal-lines:0.2 horizontal-lines:0.5 water-drops"
D=models/data
P=libero-demo-128
LIB=(.venv/bin/crt-dataset libero --expert --width 128)
clean_set() {  # OUT ARGS...: one clean set, whole or not at all
  local out=$1
  shift
  [ -d "$out" ] && return
  rm -rf "$out.partial"
  "${LIB[@]}" "$out.partial" "$@"
  mv "$out.partial" "$out"
}
clean_set $D/$P-clean --seed 21 --every 4 --episodes 6
clean_set $D/${P}dev-clean --purpose dev --seed 500 --every 8 --episodes 2
clean_set $D/${P}test-clean --purpose test --seed 1000 --every 8 --episodes 2
for spec in $SPECS; do
  name=${spec//:/_}
  [ -f $D/$P-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/$P-clean $D/$P-$name --corruption $spec --seed 21
  [ -f $D/${P}dev-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/${P}dev-clean $D/${P}dev-$name --corruption $spec --seed 500
  [ -f $D/${P}test-$name/pairs.jsonl ] || .venv/bin/crt-dataset pair $D/${P}test-clean $D/${P}test-$name --corruption $spec --seed 1000
done
