"""Where the scripted expert lets the alphabet soup go in task 7 (scene (0, 0), physics only): the
basket's bounds, its contain region's, and the can's at each phase change and when the gripper
opens over the basket. Output: basket-probe.txt."""
import numpy as np
from crt_bridge.sim import make_simulator
from crt_bridge.sim.libero_expert import Expert
from crt_bridge.sim.libero_scene import layout_for
sim = make_simulator("libero_10/7", seed=0, width=128, height=128, cameras=[], privileged_state=True)
layout = layout_for("libero_10/7")
obs = sim.reset(0, scene=(0, 0))
ex = Expert(layout)
last = None
gripper = None
for step in range(400):
    action = ex.act(obs.state)
    obs = sim.step(action)
    s = ex.scene
    soup = [n for n in s.entities if "soup" in n][0]
    if gripper is not None and gripper > 0 and action[6] < 0 and ex.phase.startswith("place alphabet"):
        print(step, "opens", "eef", np.round(s.eef_pos, 3), "soup", np.round(s.entities[soup].pos, 3),
              np.round(s.entities[soup].lo, 3), np.round(s.entities[soup].hi, 3))
    gripper = action[6]
    if step == 0:
        for n, p in s.entities.items():
            print(n, np.round(p.pos, 3), np.round(p.lo, 3), np.round(p.hi, 3))
    if ex.phase != last:
        print(step, ex.phase, "eef", np.round(s.eef_pos, 3), "soup", np.round(s.entities[soup].pos, 3), np.round(s.entities[soup].lo, 3), np.round(s.entities[soup].hi, 3))
        last = ex.phase
    if obs.success: print("success", step); break
