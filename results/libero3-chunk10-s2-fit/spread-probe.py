"""Physics-only: the task-7 expert's success on training scenes under DART noise, per basket spread.

    spread-probe.py DX,DY [TASK] [LINE_UP]

LINE_UP (m, optional): how near the hand must be over the release point before the can goes down
(``Place.line_up``; the expert's default for a drop is 0.015)."""
import json, sys, time
from dataclasses import replace
import numpy as np
from crt_bridge.sim import make_simulator
from crt_bridge.sim import libero_expert as le
from crt_bridge.vla.collect import RECIPES, rollout

spread = tuple(float(v) for v in sys.argv[1].split(","))
task = sys.argv[2] if len(sys.argv) > 2 else "libero_10/7"
line_up = float(sys.argv[3]) if len(sys.argv) > 3 else None
base = le.PLACES["basket/contain_region"]
le.PLACES["basket/contain_region"] = replace(base, spread=spread, line_up=line_up)
recipe = RECIPES["libero_10"]
act = recipe.make_expert()
sim = make_simulator(task, seed=0, width=128, height=128, cameras=[], privileged_state=True)
noise = [0.0, 0.1, 0.2]
for episode in range(30):
    scene = recipe.scene_of(0, episode)
    rng = np.random.default_rng([*scene, 7])
    t = time.monotonic()
    done = rollout(sim, act, episode=episode, sigma=noise[episode % 3], rng=rng, max_steps=recipe.max_steps,
                   noisy_dims=recipe.noisy_dims, scene=scene)
    print(json.dumps({"spread": spread, "line_up": line_up, "task": task, "episode": episode, "sigma": noise[episode % 3],
                      "success": done.success, "steps": done.steps, "wall_s": round(time.monotonic() - t, 1)}), flush=True)
