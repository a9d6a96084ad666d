#!/usr/bin/env bash
# The analyses a LIBERO protocol run's README is written from, in one file: the table beside the
# paper's LIBERO-10 rows, #15's bars (always-on and through the gate), the proxy study against an
# action-fidelity table measured before the run was read, and, given an earlier run of the same
# scenes (scene_draw), the paired comparison of every condition the two share.
#
#   scripts/libero-table-analysis.sh RUN FIDELITY_JSON [EARLIER_RUN] > RUN/analysis.md
#
# It also writes the proxy study's numbers to RUN/proxy-study.json.
# Run it only on a whole run (crt-eval has written RUN/results.json): it reads the outcomes.
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?a protocol run folder}
fidelity=${2:?an action-fidelity json (crt-eval-restore --policy ... --json)}
earlier=${3:-}
py=.venv/bin/python
[[ -f "$run/results.json" ]] || { echo "$run/results.json is missing: the run is not whole" >&2; exit 2; }

echo "## The table beside the paper's LIBERO-10 rows"; echo
$py -m crt_bridge.eval.paper "$run" --row "pi0.5 LIBERO-10" --row "SmolVLA LIBERO-10"; echo
echo "## #15's bars, always-on CRT"; echo
$py -m crt_bridge.eval.bars "$run"; echo
echo "## #15's bars, through the detect gate"; echo
$py -m crt_bridge.eval.bars "$run" --through-gate; echo
echo "## Proxy study: action fidelity ($fidelity) against success"; echo
$py -m crt_bridge.eval.proxy "$fidelity" "$run" --crt crt --json "$run/proxy-study.json"; echo
if [[ -n "$earlier" ]]; then
  echo "## Paired by scene against $earlier, condition by condition"; echo
  pairs=()
  for condition in $($py -c "import json,sys; print(' '.join(dict.fromkeys(json.loads(l)['condition'] for l in open(sys.argv[1]) if l.strip())))" "$run/episodes.jsonl"); do
    pairs+=(--pair "$condition=$condition")
  done
  $py -m crt_bridge.eval.compare "$run" "$earlier" "${pairs[@]}"
fi
