"""Expert demonstrations for the pixel policies: what the policy sees, labelled by the scripted expert.

The scripted Meta-World expert (``metaworld.policies``) reads the privileged 39-float state; the
policy we train from it sees only the camera image and the proprioceptive slice
(:data:`crt_bridge.vla.features.METAWORLD_PROPRIO`: hand xyz + gripper, LeRobot's ``agent_pos``).

DART-style noise injection (Laskey et al. 2017): in a share of the episodes the executed action is
the expert's plus Gaussian noise, while the label stays the expert's clean action, so the data
covers the states a slightly-off policy drifts into and shows how to get back. Rendering goes
through the same :class:`~crt_bridge.sim.metaworld.MetaWorldSim` as ``crt-sim``, so the pixels are
the ones the bus carries.

Two output formats, one rollout (:func:`rollout`):

- ``--format npz`` (the single-task ``crt_pixel``'s): one ``.npz`` per task (``image`` uint8
  [N,H,W,3], ``state`` float32 [N,4], ``action`` float32 [N,4], ``episode`` int32 [N]) and
  ``collect.json``. Episode ``e`` draws its scene from ``(seed, e)`` as ``crt-sim`` does.
- ``--format lerobot``: a LeRobotDataset v3 (:mod:`crt_bridge.vla.dataset`) with every frame's
  instruction as its ``task``. Episode ``e`` of a task is scene ``(seed + e // 50, e % 50)``:
  distinct placements, 50 per Meta-World seed. Failed expert episodes are dropped (counted) unless
  ``--keep-failed``.

No pickle.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crt_bridge.sim import make_simulator, resolve_tasks
from crt_bridge.sim.seeds import ReservedSeedRefused, refuse_test_seed

# Meta-World's MT1 draws 50 goal variations per seed.
VARIATIONS_PER_SEED = 50
FORMATS = ("npz", "lerobot")


@dataclass
class Episode:
    """One expert episode as the policy sees it: per step the cameras' images, the proprioceptive
    state and the expert's clean action (the label), whatever action was executed."""

    task: str
    instruction: str
    sigma: float
    scene: tuple[int, int] | None = None
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    success: bool = False

    @property
    def steps(self) -> int:
        return len(self.actions)


def rollout(sim, expert, *, episode: int, sigma: float, rng: np.random.Generator, max_steps: int,
            scene: tuple[int, int] | None = None) -> Episode:
    """Runs the scripted expert for one episode; the executed action gets N(0, sigma) noise."""
    from crt_bridge.vla.features import METAWORLD_PROPRIO

    out = Episode(sim.task, sim.instruction, sigma, scene, images={camera: [] for camera in sim.cameras})
    obs = sim.reset(episode, scene)
    for _ in range(max_steps):
        label = np.clip(expert.action(sim.task, obs.state), -1.0, 1.0).astype(np.float32)
        for camera in sim.cameras:
            out.images[camera].append(obs.images[camera])
        out.states.append(np.asarray(obs.state, dtype=np.float32)[METAWORLD_PROPRIO])
        out.actions.append(label)
        executed = label + rng.normal(0.0, sigma, size=label.shape).astype(np.float32) if sigma else label
        obs = sim.step(np.clip(executed, -1.0, 1.0))
        if obs.success or obs.truncated:
            break
    out.success = bool(obs.success)
    return out


def collect_task(task: str, *, episodes: int, seed: int, size: int, camera: str, noise: list[float],
                 max_steps: int) -> tuple[dict[str, np.ndarray], dict]:
    """``--format npz``: one task's episodes as stacked arrays (every episode, failed ones too)."""
    from crt_bridge.sim.expert import MetaWorldExpert

    expert = MetaWorldExpert()
    sim = make_simulator(task, seed=seed, width=size, height=size, cameras=[camera])
    rng = np.random.default_rng([seed, 7])
    images, states, actions, episode_ids = [], [], [], []
    successes = 0
    for episode in range(episodes):
        done = rollout(sim, expert, episode=episode, sigma=noise[episode % len(noise)], rng=rng, max_steps=max_steps)
        images += done.images[camera]
        states += done.states
        actions += done.actions
        episode_ids += [episode] * done.steps
        successes += done.success
    sim.close()
    arrays = {
        "image": np.stack(images),
        "state": np.stack(states),
        "action": np.stack(actions),
        "episode": np.asarray(episode_ids, dtype=np.int32),
    }
    return arrays, {"task": task, "episodes": episodes, "samples": len(actions), "expert_successes": successes}


def scene_of(seed: int, episode: int) -> tuple[int, int]:
    """``--format lerobot``'s scene of a task's episode ``e``: variation ``e % 50`` of seed
    ``seed + e // 50``, so a task's first 50 episodes are 50 distinct placements."""
    return seed + episode // VARIATIONS_PER_SEED, episode % VARIATIONS_PER_SEED


def scene_seeds(seed: int, episodes: int) -> list[int]:
    return sorted({scene_of(seed, episode)[0] for episode in range(episodes)})


def task_episodes(task: str, *, episodes: int, seed: int, size: int, cameras: list[str], noise: list[float],
                  max_steps: int):
    """``--format lerobot``: yields one task's expert episodes, each on its own scene, each with its
    own noise generator (seeded by the scene), so an episode does not depend on the ones before."""
    from crt_bridge.sim.expert import MetaWorldExpert

    expert = MetaWorldExpert()
    sim = make_simulator(task, seed=seed, width=size, height=size, cameras=cameras)
    try:
        for episode in range(episodes):
            scene = scene_of(seed, episode)
            rng = np.random.default_rng([*scene, 7])
            yield rollout(sim, expert, episode=episode, sigma=noise[episode % len(noise)], rng=rng,
                          max_steps=max_steps, scene=scene)
    finally:
        sim.close()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--task", action="append", required=True)
    p.add_argument("--format", choices=FORMATS, default="npz",
                   help="npz folders (crt_pixel's) or a LeRobotDataset v3 (crt_pixel_mt's)")
    p.add_argument("--episodes", type=int, default=50, help="per task")
    p.add_argument("--seed", type=int, default=100,
                   help="scene seed (lerobot: the first; episode e uses seed + e // 50); training seeds are 0-499")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--camera", action="append",
                   help="default corner2; lerobot takes several (the first is the policy's), npz one")
    p.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3],
                   help="per-episode std of the executed-action noise, cycled")
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--keep-failed", action="store_true",
                   help="lerobot: keep failed expert episodes (default: drop them, counted in collect.json)")
    p.add_argument("--repo-id", default="crt/metaworld-expert", help="lerobot: the dataset's repo id")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    cameras = args.camera or ["corner2"]
    try:
        seeds = scene_seeds(args.seed, args.episodes) if args.format == "lerobot" else [args.seed]
        for seed in seeds:
            refuse_test_seed(seed, "crt-vla-collect")
    except ReservedSeedRefused as err:
        print(err, file=sys.stderr)
        return 2
    tasks = resolve_tasks(args.task, None)
    if args.format == "lerobot":
        from crt_bridge.vla.dataset import DatasetExists, write_lerobot

        episodes = (episode for task in tasks for episode in task_episodes(
            task, episodes=args.episodes, seed=args.seed, size=args.size, cameras=cameras, noise=args.noise,
            max_steps=args.max_steps))
        settings = {"format": "lerobot", "seed": args.seed, "scene_seeds": seeds, "size": args.size,
                    "cameras": cameras, "noise": args.noise, "max_steps": args.max_steps,
                    "episodes_per_task": args.episodes, "keep_failed": args.keep_failed,
                    "argv": sys.argv[1:] if argv is None else argv}
        try:
            write_lerobot(args.out, episodes, repo_id=args.repo_id, cameras=cameras, size=args.size,
                          keep_failed=args.keep_failed, settings=settings, progress=print)
        except DatasetExists as err:
            print(f"crt-vla-collect: {err}", file=sys.stderr)
            return 2
        return 0
    if len(cameras) != 1:
        print("crt-vla-collect: --format npz records one camera", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"seed": args.seed, "size": args.size, "camera": cameras[0], "noise": args.noise, "tasks": []}
    for task in tasks:
        start = time.monotonic()
        arrays, info = collect_task(task, episodes=args.episodes, seed=args.seed, size=args.size,
                                    camera=cameras[0], noise=args.noise, max_steps=args.max_steps)
        np.savez(args.out / f"{task.replace('/', '__')}.npz", **arrays)
        info["wall_s"] = round(time.monotonic() - start, 1)
        summary["tasks"].append(info)
        print(json.dumps(info), flush=True)
    (args.out / "collect.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
