"""The LIBERO expert physics-only through the collector's own task_episodes, with a drift B:
    probe.py TASK SEED EPISODES B   (one JSON line per episode; see README.md)

Besides success, per episode: the median |label x, y| over the last 5 steps of each held stretch,
in action units. The expert's controller asks 10 x its error, so where it holds still against a
bias b the label is -b, and the hand stands |b| / 10 m off its aim."""
import json
import sys
import time

import numpy as np

from crt_bridge.vla.collect import RECIPES, task_episodes

task, seed, n, drift = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
opts = {"privileged_state": True}
t = time.monotonic()
for i, ep in enumerate(task_episodes(task, RECIPES["libero_10"], episodes=n, seed=seed, size=32, cameras=[],
                                     noise=[0.0, 0.1, 0.2], max_steps=520, simulator_options=opts, drift=drift)):
    labels = np.stack(ep.actions)
    ends = [(start + steps - 5, start + steps) for start, steps, _, _ in ep.drifts if start + steps <= ep.steps]
    pushed = [float(np.median(np.abs(labels[a:b, :2]))) for a, b in ends]
    bias = [float(np.median(np.abs(s[2:]))) for s in ep.drifts if s[0] + s[1] <= ep.steps]
    print(json.dumps({"task": task, "drift": drift, "episode": i, "sigma": ep.sigma, "steps": ep.steps,
                      "success": ep.success, "stretches": len(ends),
                      "median_bias": round(float(np.median(bias)), 3) if bias else None,
                      "median_label_at_stretch_end": round(float(np.median(pushed)), 3) if pushed else None,
                      "s": round(time.monotonic() - t, 1)}), flush=True)
