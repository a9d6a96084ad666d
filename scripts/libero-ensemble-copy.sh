#!/bin/bash
# A copy of one crt_pixel_mt snapshot played with ACT's temporal ensemble (issue #16): the same
# weights and normaliser, the config changed to one action per chunk and the ensemble coefficient
# (default 0.01, ACT's value). The shipped fourth LIBERO policy is such a copy.
#   scripts/libero-ensemble-copy.sh SNAPSHOT_DIR OUT_DIR [COEFF]
set -euo pipefail
cd "$(dirname "$0")/.."
src=$1
dst=$2
coeff=${3:-0.01}
[ -f "$src/config.json" ] || { echo "$0: no snapshot in $src" >&2; exit 2; }
[ ! -e "$dst" ] || { echo "$0: $dst exists" >&2; exit 2; }
mkdir -p "$(dirname "$dst")"
cp -r "$src" "$dst"
.venv/bin/python - "$dst/config.json" "$coeff" <<'PY'
import json
import sys

path, coeff = sys.argv[1], float(sys.argv[2])
with open(path) as f:
    config = json.load(f)
config.update(n_action_steps=1, temporal_ensemble_coeff=coeff)
with open(path, "w") as f:
    json.dump(config, f, indent=4)
PY
echo "$dst: n_action_steps 1, temporal_ensemble_coeff $coeff"
