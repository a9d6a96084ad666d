"""Where the scripted expert lets the alphabet soup go in task 7 (scene (0, 0), physics only): the
basket's bounds, its contain region's, and the can's at each phase change. Output: basket-probe.txt."""
import numpy as np
from crt_bridge.sim import make_simulator
from crt_bridge.sim.libero_expert import Expert
from crt_bridge.sim.libero_scene import layout_for
sim = make_simulator("libero_10/7", seed=0, width=128, height=128, cameras=[], privileged_state=True)
layout = layout_for("libero_10/7")
obs = sim.reset(0, scene=(0, 0))
ex = Expert(layout)
last = None
for step in range(400):
    obs = sim.step(ex.act(obs.state))
    s = ex.scene
    if step == 0:
        for n, p in s.entities.items():
            print(n, np.round(p.pos, 3), np.round(p.lo, 3), np.round(p.hi, 3))
    if ex.phase != last:
        soup = [n for n in s.entities if "soup" in n][0]
        print(step, ex.phase, "eef", np.round(s.eef_pos, 3), "soup", np.round(s.entities[soup].pos, 3), np.round(s.entities[soup].lo, 3), np.round(s.entities[soup].hi, 3))
        last = ex.phase
    if obs.success: print("success", step); break
