#!/bin/bash
# Dev-scene check of one LIBERO crt_pixel_mt snapshot (issue #16): each task x the five dev init
# states (30-34) of dev seed 500, clean frames, both 128² cameras in the fast render, LIBERO's
# 520-step cap.
#   scripts/libero-dev.sh RUN EPOCH TASK_INDEX...
# RUN is a training folder under runs/vla/ (its epochs/EPOCH snapshot is checked). This writes a dev
# protocol per snapshot: ad-hoc crt-eval has no render-quality setting (the policy learned the fast
# render), and a protocol pins the snapshot's sha256 and runs every snapshot on the same scenes
# (scene_draw). CRT_ZENOH_PORT=N (crt-eval's) runs it beside another check. Results in
# runs/vla/RUN-dev/EPOCH/.
# A wider dev set: DEV_SEEDS="501 502" DEV_EPISODES=10 DEV_NAME=wide (dev seeds are 500-999; each
# seed holds the five dev init states with its own fixture placements). Results then in
# runs/vla/RUN-dev/EPOCH-wide/. Only tasks whose fixtures LIBERO places at reset (task 5's caddy)
# gain scenes so: elsewhere (tasks 1 and 7) a scene is its init state alone, and crt-eval refuses
# the repeats.
set -euo pipefail
cd "$(dirname "$0")/.."
run=$1
epoch=$2
shift 2
[ $# -gt 0 ] || { echo "usage: $0 RUN EPOCH TASK_INDEX..." >&2; exit 2; }
policy="runs/vla/$run/epochs/$epoch"
[ -d "$policy" ] || { echo "$0: no snapshot $policy" >&2; exit 2; }
tasks=$(printf '"libero_10/%s", ' "$@")
out="runs/vla/$run-dev"
seeds=$(printf '%s, ' ${DEV_SEEDS:-500})
episodes=${DEV_EPISODES:-5}
check=$epoch${DEV_NAME:+-$DEV_NAME}
mkdir -p "$out"
sha=$(.venv/bin/python -c "import sys; from pathlib import Path; from crt_bridge.bus.health import directory_sha256; print(directory_sha256(Path(sys.argv[1])))" "$policy")
cat > "$out/$check.toml" <<EOF
name = "libero-dev-$run-$check"
purpose = "dev"
benchmark = "libero"
tasks = [${tasks%, }]
scene_seeds = [${seeds%, }]
scene_draw = "libero-dev"
episodes_per_task = $episodes
max_steps = 520
size = 128
render_quality = "fast"

[policy]
path = "$policy"
sha256 = "$sha"
EOF
nice -n 5 .venv/bin/crt-eval --protocol "$out/$check.toml" --out "$out/$check" --bin-dir target/release --no-progress \
  > "$out/$check.log" 2>&1
