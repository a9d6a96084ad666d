#!/usr/bin/env python
"""Does a LIBERO policy succeed on the scenes it was trained on? (issue #16's diagnostic)

A policy that fails its held-out init states may not have learned the task at all (fitting), or
may have learned its 30 training scenes and not what they share (generalisation). The two want
different levers: more epochs or capacity, or more scenes. This runs the policy in process (no
bus, the frames exactly as the bridge publishes them, the same ``Actor`` crt-vla acts with) on a
task's training scenes: the first ``--episodes`` of the collector's own scene rule, with its
cameras, render and 520-step cap (``crt_bridge.vla.collect.RECIPES["libero_10"]``), clean. It
prints one JSON line per episode. It is not a protocol: training scenes are not evaluation
scenes, and nothing here is selected on.

    scripts/libero-fit-check.py POLICY_DIR --task libero_10/7 --seed 0 --episodes 5 > out.jsonl

``--dev`` runs the dev scenes instead, those of ``crt-eval``'s dev protocols: the dev init states
(30-34) under a dev ``--seed`` (500-999). Tracing a dev failure is diagnosis on dev, as the rules
allow; test scenes are never run here.

``--trace FILE`` says where things went: every ``--every`` steps, one JSON line with the hand and,
for each object the goal places, its box and the box of the region it goes into. The simulator
then reads its privileged scene as well; the policy still sees only the 9 proprio floats
(``proprio_state`` drops the rest).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from crt_bridge.sim import make_simulator
from crt_bridge.sim.libero_scene import layout_for
from crt_bridge.sim.seeds import DEV_SEEDS, libero_scene
from crt_bridge.vla.collect import RECIPES
from crt_bridge.vla.policy import Actor, load_policy

RECIPE = RECIPES["libero_10"]


def save_frame(path: Path, image) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).resize((256, 256)).save(path)


def trace_line(layout, state, episode: int, step: int, action) -> dict:
    """Where the hand and the goal's objects are, against the regions they go into (m, world), and
    the action the policy played last (None before the first)."""
    scene = layout.parse(state)
    box = lambda name: [[round(float(v), 4) for v in scene.entities[name].lo],  # noqa: E731
                        [round(float(v), 4) for v in scene.entities[name].hi]]
    # Only (in O R) and (on O T) place an object; other predicates (turnon X, close X) have one argument.
    places = [predicate[1:] for predicate in layout.goal if predicate[0] in ("in", "on")]
    placed = {obj: {"box": box(obj), "target": target, "target_box": box(target)} for obj, target in places}
    return {"episode": episode, "step": step, "eef": [round(float(v), 4) for v in scene.eef_pos],
            "opening": round(float(scene.gripper[0] - scene.gripper[1]), 4), "objects": placed,
            "action": None if action is None else [round(float(v), 3) for v in action]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", type=Path)
    p.add_argument("--task", required=True, help="libero_10/<index>")
    p.add_argument("--seed", type=int, default=0, help="the collection's training seed (with --dev: a dev seed)")
    p.add_argument("--dev", action="store_true", help="the dev init states (30-34) of dev seed --seed")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--first", type=int, default=0, help="the first episode index of the collection")
    p.add_argument("--max-steps", type=int, default=RECIPE.max_steps)
    p.add_argument("--frames", type=Path, help="save each episode's agentview every --every steps here (PNG)")
    p.add_argument("--every", type=int, default=40)
    p.add_argument("--trace", type=Path, help="append where the hand and the goal's objects are, every --every steps")
    args = p.parse_args(argv)
    if args.dev and args.seed not in DEV_SEEDS:
        print(f"libero-fit-check: --dev runs dev scenes: --seed must be a dev seed "
              f"({DEV_SEEDS.start}-{DEV_SEEDS.stop - 1}), not {args.seed}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    actor = Actor(load_policy(str(args.policy)))
    sim = make_simulator(args.task, seed=args.seed, width=128, height=128, cameras=list(RECIPE.cameras),
                         render_quality=RECIPE.simulator_options["render_quality"],
                         privileged_state=args.trace is not None)
    layout = layout_for(args.task) if args.trace else None
    trace = open(args.trace, "a") if args.trace else None  # noqa: SIM115
    for episode in range(args.first, args.first + args.episodes):
        scene = libero_scene("dev", args.seed, episode) if args.dev else RECIPE.scene_of(args.seed, episode)
        started = time.monotonic()
        obs = sim.reset(episode, scene=scene)
        actor.reset()
        steps = 0
        action = None
        while not (obs.success or obs.truncated) and steps < args.max_steps:
            if args.frames and steps % args.every == 0:
                save_frame(args.frames / f"{args.task.replace('/', '-')}-s{args.seed}-e{episode}-{steps:03d}.png",
                           obs.images["agentview"])
            if trace and steps % args.every == 0:
                print(json.dumps(trace_line(layout, obs.state, episode, steps, action)), file=trace, flush=True)
            action = actor.action(args.task, sim.instruction, obs.images, obs.state)
            obs = sim.step(action)
            steps += 1
        print(json.dumps({"task": args.task, "seed": args.seed, "episode": episode, "scene": list(scene),
                          "success": bool(obs.success), "steps": steps,
                          "wall_s": round(time.monotonic() - started, 1)}), flush=True)
        if trace:
            print(json.dumps(trace_line(layout, obs.state, episode, steps, action)), file=trace, flush=True)
    if trace:
        trace.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
