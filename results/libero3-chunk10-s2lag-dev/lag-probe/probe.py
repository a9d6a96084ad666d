"""The task-7 expert physics-only through the collector's own task_episodes, with a gripper lag K:
    probe.py TASK SEED EPISODES K   (one JSON line per episode; see README.md)"""
import json, sys, time
from crt_bridge.vla.collect import RECIPES, task_episodes
task, seed, n, lag = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
r = RECIPES["libero_10"]
opts = {"privileged_state": True}
t = time.monotonic()
for i, ep in enumerate(task_episodes(task, r, episodes=n, seed=seed, size=32, cameras=[], noise=[0.0, 0.1, 0.2],
                                     max_steps=520, simulator_options=opts, gripper_lag=lag)):
    print(json.dumps({"task": task, "lag": lag, "episode": i, "sigma": ep.sigma, "steps": ep.steps, "success": ep.success,
                      "lags": ep.gripper_lags, "open_labels": int(sum(a[-1] < 0 for a in ep.actions)), "s": round(time.monotonic()-t,1)}), flush=True)
