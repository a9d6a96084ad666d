"""Expert demonstrations for the pixel policy: what the policy sees, labelled by the scripted expert.

The scripted Meta-World expert (``metaworld.policies``) reads the privileged 39-float state; the
policy we train from it sees only the camera image and the proprioceptive slice
(:data:`crt_bridge.vla.features.METAWORLD_PROPRIO`: hand xyz + gripper, LeRobot's ``agent_pos``).

DART-style noise injection (Laskey et al. 2017): in a share of the episodes the executed action is
the expert's plus Gaussian noise, while the label stays the expert's clean action, so the data
covers the states a slightly-off policy drifts into and shows how to get back. Rendering goes
through the same :class:`~crt_bridge.sim.metaworld.MetaWorldSim` as ``crt-sim``, so the pixels are
the ones the bus carries.

Output: one ``.npz`` per task (``image`` uint8 [N,H,W,3], ``state`` float32 [N,4], ``action``
float32 [N,4], ``episode`` int32 [N]) and ``collect.json`` with what was collected. No pickle.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from crt_bridge.sim import make_simulator, resolve_tasks
from crt_bridge.sim.seeds import ReservedSeedRefused, refuse_test_seed


def collect_task(task: str, *, episodes: int, seed: int, size: int, camera: str, noise: list[float],
                 max_steps: int) -> tuple[dict[str, np.ndarray], dict]:
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.vla.features import METAWORLD_PROPRIO

    expert = MetaWorldExpert()
    sim = make_simulator(task, seed=seed, width=size, height=size, cameras=[camera])
    rng = np.random.default_rng([seed, 7])
    images, states, actions, episode_ids = [], [], [], []
    successes = 0
    for episode in range(episodes):
        sigma = noise[episode % len(noise)]
        obs = sim.reset(episode)
        for _ in range(max_steps):
            label = np.clip(expert.action(task, obs.state), -1.0, 1.0).astype(np.float32)
            images.append(obs.images[camera])
            states.append(np.asarray(obs.state, dtype=np.float32)[METAWORLD_PROPRIO])
            actions.append(label)
            episode_ids.append(episode)
            executed = label + rng.normal(0.0, sigma, size=label.shape).astype(np.float32) if sigma else label
            obs = sim.step(np.clip(executed, -1.0, 1.0))
            if obs.success or obs.truncated:
                break
        successes += bool(obs.success)
    sim.close()
    arrays = {
        "image": np.stack(images),
        "state": np.stack(states),
        "action": np.stack(actions),
        "episode": np.asarray(episode_ids, dtype=np.int32),
    }
    return arrays, {"task": task, "episodes": episodes, "samples": len(actions), "expert_successes": successes}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-vla-collect", description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--task", action="append", required=True)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=100, help="keep it apart from the evaluation seeds")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--camera", default="corner2")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3],
                        help="per-episode std of the executed-action noise, cycled")
    parser.add_argument("--max-steps", type=int, default=200)
    args = parser.parse_args(argv)
    try:
        refuse_test_seed(args.seed, "crt-vla-collect")
    except ReservedSeedRefused as err:
        print(err, file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"seed": args.seed, "size": args.size, "camera": args.camera, "noise": args.noise, "tasks": []}
    for task in resolve_tasks(args.task, None):
        start = time.monotonic()
        arrays, info = collect_task(task, episodes=args.episodes, seed=args.seed, size=args.size,
                                    camera=args.camera, noise=args.noise, max_steps=args.max_steps)
        np.savez(args.out / f"{task.replace('/', '__')}.npz", **arrays)
        info["wall_s"] = round(time.monotonic() - start, 1)
        summary["tasks"].append(info)
        print(json.dumps(info), flush=True)
    (args.out / "collect.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
