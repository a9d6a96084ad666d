#!/usr/bin/env bash
# Were the differences between the always-on and the gated rows of ../libero3-chunk10-s2-test the
# detect gate's, or the machine's? The test log's last 61 episodes (of the gated lines-0.2 and
# water-drops rows) ran in a later sitting, on another machine, than the always-on rows they pair
# with. This reruns, on the machine it is run on, every always-on episode of those two rows whose
# gated twin ended otherwise, and writes reruns.jsonl (the rerun episodes) and comparison.md.
# The test log is only read: the rerun resumes a scratch copy of it, less the episodes to rerun.
set -euo pipefail
cd "$(dirname "$0")/../.."
HERE=results/libero3-chunk10-s2-numerics
TEST=results/libero3-chunk10-s2-test
SCRATCH=$(mktemp -d)
trap 'rm -rf "$SCRATCH"' EXIT
.venv/bin/python - "$TEST/episodes.jsonl" "$SCRATCH/episodes.jsonl" <<'PY'
import json, sys
records = [json.loads(line) for line in open(sys.argv[1])]
by_key = {(r["condition"], r["task"], r["episode"]): r for r in records}
def differs(r):
    twin = by_key.get((r["condition"] + "@detect", r["task"], r["episode"]))
    return (r["condition"] in ("horizontal-lines:0.2+crt", "water-drops+crt")
            and (twin["steps"], twin["success"]) != (r["steps"], r["success"]))
with open(sys.argv[2], "w") as out:
    out.writelines(json.dumps(r, sort_keys=True) + "\n" for r in records if not differs(r))
print(f"rerunning {sum(map(differs, records))} always-on episodes whose gated twin ended otherwise")
PY
.venv/bin/crt-eval --protocol eval/protocols/libero3-chunk10-s2-test.toml --out "$SCRATCH" \
  --bin-dir target/release --no-progress --zenoh-port 7565
.venv/bin/python - "$TEST/episodes.jsonl" "$SCRATCH/episodes.jsonl" "$HERE" <<'PY'
import json, sys
from pathlib import Path
test = {(r["condition"], r["task"], r["episode"]): r for r in map(json.loads, open(sys.argv[1]))}
reruns = [r for r in map(json.loads, open(sys.argv[2]))
          if test.get((r["condition"], r["task"], r["episode"])) != r]
here = Path(sys.argv[3])
(here / "reruns.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in reruns))
lines = ["| condition | task | episode | in the test log: steps, success | gated twin (third sitting): steps, "
         "success, images passed through | rerun here: steps, success | rerun equals |",
         "|---|---|---:|---|---|---|---|"]
for r in reruns:
    first = test[(r["condition"], r["task"], r["episode"])]
    gated = test[(r["condition"] + "@detect", r["task"], r["episode"])]
    outcome = lambda e: f"{e['steps']}, {'yes' if e['success'] else 'no'}"
    equals = ("the gated twin" if (r["steps"], r["success"]) == (gated["steps"], gated["success"])
              else "the test log" if (r["steps"], r["success"]) == (first["steps"], first["success"])
              else "neither")
    lines.append(f"| {r['condition']} | {r['task']} | {r['episode']} | {outcome(first)} | "
                 f"{outcome(gated)}, {gated['gate_passed_through']} | {outcome(r)} | {equals} |")
(here / "comparison.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
PY
