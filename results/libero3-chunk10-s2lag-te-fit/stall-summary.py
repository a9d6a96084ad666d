#!/usr/bin/env python
"""Where each traced episode stood still at its end, and next to what.

Reads a ``scripts/libero-fit-check.py --trace`` file and prints one line per episode: each goal
object's box centre and whether it lies in its target region (LIBERO's ``In`` reads the body's
position; the box centre stands in for it), the object the hand ended nearest to and how far, the
fingers' opening, since when the hand has stood within 2 cm of where it ends, and the gripper
output over those steps (robosuite's Panda gripper integrates its sign, so a run of one sign moves
the fingers and a mixed run holds them).

    python stall-summary.py TRACE.jsonl
"""

from __future__ import annotations

import json
import math
import sys

from crt_bridge.vla import fit_trace


def centre(box: list[list[float]]) -> list[float]:
    lo, hi = box
    return [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]


def inside(point: list[float], box: list[list[float]]) -> bool:
    lo, hi = box
    return all(lo[i] <= point[i] <= hi[i] for i in range(3))


def summary(rows: list[dict]) -> dict:
    last = rows[-1]
    end = last["eef"]
    still_since = fit_trace.still_since(rows)
    objects = {name: {"centre": [round(v, 3) for v in centre(o["box"])],
                      "in_target": inside(centre(o["box"]), o["target_box"])}
               for name, o in last["objects"].items()}
    distance = {name: math.dist(end, o["centre"]) for name, o in objects.items()}
    nearest = min(distance, key=distance.get)
    grips = [row["action"][-1] for row in rows if row["step"] > still_since and row["action"] is not None]
    return {
        "episode": last["episode"], "steps": last["step"], "objects": objects,
        "hand": end, "nearest": nearest, "nearest_m": round(distance[nearest], 3),
        "opening": last["opening"], "hand_still_since_step": still_since,
        "gripper_output_there": {
            "n": len(grips), "negative": sum(g < 0 for g in grips),
            "mean": round(sum(grips) / len(grips), 3) if grips else None,
        },
    }


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    for rows in fit_trace.episodes(sys.argv[1]):
        print(json.dumps(summary(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
