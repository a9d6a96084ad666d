"""expert-rebuild.json: the scripted experts' episodes collected again on this machine against
the third LIBERO policy's recorded collections, from the logs of

    python -m crt_bridge.vla.rebuild sim-bridge/checkpoints/libero10-3task-chunk10-s2 --out runs/vla/rebuilt

read as far as they got (each episode is one JSON line in OUT/<collection>-<task>.log), and of
the separate first-twelve check of the seed-2 task-7 collection (crt-vla-collect /tmp/s2t7 ...
--episodes 12 --task libero_10/7), when its log is given.

    .venv/bin/python results/libero3-chunk10-s2-numerics/expert-rebuild.py [S2T7_LOG]
"""

import json
import sys
from pathlib import Path

from crt_bridge.eval.host import this_host
from crt_bridge.vla.rebuild import EPISODE_FIELDS, plan

CHECKPOINT = Path("sim-bridge/checkpoints/libero10-3task-chunk10-s2")
HERE = Path(__file__).parent


def episodes_in(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()
            if line.startswith('{"task"') and '"scene"' in line]


def compared(name: str, recorded: list[dict], rebuilt: list[dict]) -> dict:
    rows = []
    for number, (old, new) in enumerate(zip(recorded, rebuilt, strict=False)):
        if any(old[f] != new[f] for f in EPISODE_FIELDS):
            rows.append({"episode": number, "recorded": [old["steps"], old["success"]],
                         "here": [new["steps"], new["success"]]})
    return {"collection": name, "compared": min(len(recorded), len(rebuilt)), "recorded": len(recorded),
            "other_steps": len(rows), "other_outcome": sum(r["recorded"][1] != r["here"][1] for r in rows),
            "episodes": rows}


collections = [compared(c.out.name, c.episodes, episodes_in(c.log))
               for c in plan(CHECKPOINT, Path("runs/vla/rebuilt")) if c.log.exists()]
# The rebuild's episodes only: the separate check repeats some of them.
total = {k: sum(c[k] for c in collections) for k in ("compared", "other_steps", "other_outcome")}
separate = None
if len(sys.argv) > 1:
    record = json.loads((CHECKPOINT / "provenance" / "collect-s2-libero_10__7.json").read_text())
    separate = compared("first twelve of collect-s2-libero_10__7", record["episode_log"],
                        episodes_in(Path(sys.argv[1])))
host, description = this_host()
(HERE / "expert-rebuild.json").write_text(json.dumps(
    {"host": host, "host_description": description, "total": total, "collections": collections,
     "separate_check": separate}, indent=1) + "\n")
print(total)
