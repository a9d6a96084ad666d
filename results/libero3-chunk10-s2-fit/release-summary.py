#!/usr/bin/env python
"""Where each traced task-7 episode ended with the soup can, and what the gripper output did there.

Reads ``release-trace.jsonl`` (``scripts/libero-fit-check.py --trace``, every 10 steps) and prints
one line per episode: the can's box at the end, whether its centre is in the basket's contain region
(LIBERO's ``In`` treats the object as a point, its body's position; here its box's centre), whether the
fingers are still shut on it, since when the hand has stood within 2 cm of where it ends, and the
policy's gripper output over those steps (robosuite's Panda gripper integrates its sign, so the
fingers open only under a run of negative outputs).

    python release-summary.py [release-trace.jsonl]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from crt_bridge.vla import fit_trace

CAN = "alphabet_soup_1"
# The open gripper's opening is ~0.079 m; shut on the 6.3 cm can it is ~0.064.
SHUT_ON_CAN = (0.060, 0.070)


def summary(rows: list[dict]) -> dict:
    last = rows[-1]
    can = last["objects"][CAN]
    (lo, hi), (target_lo, target_hi) = can["box"], can["target_box"]
    still_since = fit_trace.still_since(rows)
    grips = [row["action"][-1] for row in rows if row["step"] > still_since and row["action"] is not None]
    return {
        "episode": last["episode"], "steps": last["step"],
        "can_lo": lo, "can_hi": hi,
        "can_centre_in_region": all(target_lo[i] <= (lo[i] + hi[i]) / 2 <= target_hi[i] for i in range(3)),
        "fingers_shut_on_can": SHUT_ON_CAN[0] < last["opening"] < SHUT_ON_CAN[1],
        "hand_still_since_step": still_since,
        "gripper_output_there": {
            "n": len(grips), "min": min(grips, default=None), "max": max(grips, default=None),
            "mean": round(sum(grips) / len(grips), 3) if grips else None,
            "negative": sum(g < 0 for g in grips),
        },
    }


def main() -> int:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("release-trace.jsonl")
    for rows in fit_trace.episodes(path):
        print(json.dumps(summary(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
