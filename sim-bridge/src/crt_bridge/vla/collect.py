"""Expert demonstrations for the pixel policies: what the policy sees, labelled by the scripted expert.

The scripted experts read the privileged state: Meta-World's (``metaworld.policies``) the full
39-float observation, LIBERO-10's (:mod:`crt_bridge.sim.libero_expert`) the task's privileged scene
(``LiberoSim(privileged_state=True)``). The policy trained from them sees only the cameras, as
LeRobot's policies of the benchmark see them (:func:`crt_bridge.vla.features.policy_view`: LIBERO
mirrored), and the proprioception in LeRobot's layout (:func:`crt_bridge.vla.features.proprio_state`:
Meta-World hand xyz + gripper, LIBERO end-effector pose + fingers).

DART-style noise injection (Laskey et al. 2017): in a share of the episodes the executed action is
the expert's plus Gaussian noise, while the label stays the expert's clean action, so the data
covers the states a slightly-off policy drifts into and shows how to get back. LIBERO's gripper
command stays clean (the expert's +-1: a noisy one would only open or close it by chance). Rendering
goes through the same simulators as ``crt-sim``, so the pixels are the ones the bus carries (LIBERO
in its ``fast`` render quality, the one new LIBERO data is recorded with).

Gripper lag (``--gripper-lag K``, LIBERO): the same idea for the gripper. When the expert's command
flips (close at a grasp, open at a release), the executed command keeps its old value for a number
of steps drawn from 0..K, while the labels say the new one and the expert waits (its skill is not
stepped, :meth:`~crt_bridge.sim.libero_expert.Expert.waiting`). The data then shows the hand at the
release point, fingers still shut, labelled "open", for several frames where the expert alone gives
one; a policy that reaches that state late or slightly off has its answer there. Recorded per
episode (``gripper_lags``) and in the collection's settings; 0, the default, changes nothing.

Drift (``--drift B``, LIBERO): DART's noise, but held. The per-step noise above averages out under
the expert's proportional control, so the hand strays about a centimetre at most; a policy at 128²
misses a grasp or a placing descent by 2-4 cm and then pushes into a rim or an object's top, where
no label says what to do. So the executed hand's x and y get a bias held for a stretch of 10-30
steps, drawn from N(0, B) per axis (clipped to 2B), then none for 10-30 steps, alternating. The
expert's controller closes half its error a step (5 cm an action unit, gain 10), so a held bias b
leaves the hand b / 10 m off where the expert aims (B = 0.25: 2.5 cm), and the expert's labels
there say how to get back. When the stretch ends the hand goes back, and the data shows it. Recorded
per episode (``drifts``: start, steps, bias x, bias y) and in the collection's settings; 0, the
default, changes nothing.

What differs per benchmark is one :class:`Recipe` (:data:`RECIPES`) and the dataset's declaration
(:data:`crt_bridge.vla.dataset.SPECS`); one run collects one benchmark. Two output formats, one
rollout (:func:`rollout`):

- ``--format npz`` (the single-task ``crt_pixel``'s, Meta-World only): one ``.npz`` per task
  (``image`` uint8 [N,H,W,3], ``state`` float32 [N,4], ``action`` float32 [N,4], ``episode`` int32
  [N]) and ``collect.json``. Episode ``e`` draws its scene from ``(seed, e)`` as ``crt-sim`` does.
- ``--format lerobot``: a LeRobotDataset v3 (:mod:`crt_bridge.vla.dataset`) with every frame's
  instruction as its ``task``; with ``--per-task``, one per task under ``OUT/tasks/``, and the same
  command run again carries on after a stop. Meta-World: episode ``e`` of a task is scene
  ``(seed + e // 50, e % 50)``: distinct placements, 50 per Meta-World seed. LIBERO: episode ``e``
  starts from training init state ``e % 30`` with its own fixture placement, drawn from ``(seed,
  e)`` (:func:`libero_scene_of`). Failed expert episodes are dropped (counted) unless
  ``--keep-failed``.

No pickle.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crt_bridge.sim import make_simulator, resolve_tasks
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT
from crt_bridge.sim.seeds import (
    LIBERO_INIT_STATES,
    ReservedSeedRefused,
    libero_scene,
    refuse_test_init_state,
    refuse_test_seed,
)
from crt_bridge.vla.dataset import (
    CollectionMismatch,
    DatasetExists,
    single_benchmark,
    task_slug,
    write_lerobot,
    write_per_task,
)
from crt_bridge.vla.features import policy_view, proprio_state

# Meta-World's MT1 draws 50 goal variations per seed.
VARIATIONS_PER_SEED = 50
FORMATS = ("npz", "lerobot")
WHO = "crt-vla-collect"

# The expert's action for a frame: (task, privileged state, episode, step) -> action.
ExpertAction = Callable[[str, np.ndarray, int, int], np.ndarray]


@dataclass(frozen=True)
class Labels:
    """A scripted expert as the collector asks it for labels."""

    action: ExpertAction  # the label of a frame; the expert's skill advances
    # The label of a frame while the expert waits (--gripper-lag holds its gripper command back):
    # its skill does not advance. None: this benchmark's expert cannot wait.
    waiting: ExpertAction | None = None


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
    gripper_lags: list[int] = field(default_factory=list)  # --gripper-lag's draws, one per flip
    drifts: list[list[float]] = field(default_factory=list)  # --drift's stretches: start, steps, bias x, y

    @property
    def steps(self) -> int:
        return len(self.actions)


def with_noise(label: np.ndarray, sigma: float, rng: np.random.Generator, noisy_dims: int) -> np.ndarray:
    """The executed action: ``label`` with N(0, sigma) added to its first ``noisy_dims`` floats."""
    if not sigma:
        return label
    executed = label.copy()
    executed[:noisy_dims] += rng.normal(0.0, sigma, size=noisy_dims).astype(np.float32)
    return executed


# --drift's stretches: each held bias, and each gap between them, lasts this many steps (inclusive).
DRIFT_STEPS = (10, 30)


def drift_schedule(scale: float, steps: int, rng: np.random.Generator) -> tuple[np.ndarray, list[list[float]]]:
    """``--drift``'s bias of the executed hand's x and y at each of ``steps`` steps ([steps, 2]):
    gaps and held biases alternating, a gap first, each 10-30 steps long; a bias is N(0, scale) per
    axis, clipped to 2 scale. Also the stretches, as [start, steps, bias x, bias y]."""
    bias = np.zeros((steps, 2), np.float32)
    stretches: list[list[float]] = []
    start, held = 0, False
    while start < steps:
        length = int(rng.integers(DRIFT_STEPS[0], DRIFT_STEPS[1] + 1))
        if held:
            b = np.clip(rng.normal(0.0, scale, size=2), -2 * scale, 2 * scale).astype(np.float32)
            bias[start:start + length] = b
            stretches.append([start, min(length, steps - start), round(float(b[0]), 4), round(float(b[1]), 4)])
        start += length
        held = not held
    return bias, stretches


def rollout(sim, expert: Labels, *, episode: int, sigma: float, rng: np.random.Generator, max_steps: int,
            noisy_dims: int, scene: tuple[int, int] | None = None, gripper_lag: int = 0,
            lag_rng: np.random.Generator | None = None, drift: float = 0.0,
            drift_rng: np.random.Generator | None = None) -> Episode:
    """Runs the scripted expert for one episode; the executed action gets N(0, sigma) noise on its
    first ``noisy_dims`` floats; with ``gripper_lag``, its gripper command (the last float) held
    back after each flip for a number of steps drawn from ``lag_rng``; with ``drift``, a bias held
    for stretches on its x and y, drawn from ``drift_rng`` (see the module's docstring)."""
    if gripper_lag and (expert.waiting is None or lag_rng is None):
        raise ValueError("a gripper lag needs an expert that can wait and a generator for the lags")
    if drift and drift_rng is None:
        raise ValueError("a drift needs a generator for its biases")
    out = Episode(sim.task, sim.instruction, sigma, scene, images={camera: [] for camera in sim.cameras})
    bias = None
    if drift:
        bias, out.drifts = drift_schedule(drift, max_steps, drift_rng)
    obs = sim.reset(episode, scene)
    held = 0  # steps the executed gripper command still keeps its old value
    commanded = executed_gripper = None  # the expert's last gripper command, and the one executed last
    for step in range(max_steps):
        ask = expert.waiting if held else expert.action
        label = np.clip(ask(sim.task, obs.state, episode, step), -1.0, 1.0).astype(np.float32)
        if gripper_lag and commanded is not None and np.sign(label[-1]) != np.sign(commanded):
            held = int(lag_rng.integers(0, gripper_lag + 1))
            out.gripper_lags.append(held)
        commanded = label[-1]
        for camera in sim.cameras:
            out.images[camera].append(np.ascontiguousarray(policy_view(sim.task, obs.images[camera])))
        out.states.append(proprio_state(sim.task, obs.state))
        out.actions.append(label)
        executed = with_noise(label, sigma, rng, noisy_dims)
        if bias is not None:
            executed = executed.copy()
            executed[:2] += bias[step]
        executed = np.clip(executed, -1.0, 1.0)
        if held:
            executed[-1] = executed_gripper
            held -= 1
        executed_gripper = executed[-1]
        obs = sim.step(executed)
        if obs.success or obs.truncated:
            break
    out.success = bool(obs.success)
    # The schedule was drawn for max_steps; keep the stretches the episode reached.
    out.drifts = [stretch for stretch in out.drifts if stretch[0] < out.steps]
    return out


def scene_of(seed: int, episode: int) -> tuple[int, int]:
    """Meta-World's scene of a task's episode ``e`` (``--format lerobot``): variation ``e % 50`` of
    seed ``seed + e // 50``, so a task's first 50 episodes are 50 distinct placements."""
    return seed + episode // VARIATIONS_PER_SEED, episode % VARIATIONS_PER_SEED


def libero_scene_of(seed: int, episode: int) -> tuple[int, int]:
    """LIBERO's scene of a task's episode ``e``: the training init state ``e % 30``, each episode on
    a fixture placement of its own (the first 30 on ``(seed, e)`` itself; :func:`libero_scene`)."""
    return libero_scene("train", seed, episode)


def refuse_metaworld_test_scene(scene: tuple[int, int], who: str) -> None:
    refuse_test_seed(scene[0], who)


def refuse_libero_test_scene(scene: tuple[int, int], who: str) -> None:
    refuse_test_seed(scene[0], who)
    refuse_test_init_state(scene[1] % LIBERO_INIT_STATES, who)


def scene_seeds(seed: int, episodes: int, scenes: Callable[[int, int], tuple[int, int]] = scene_of) -> list[int]:
    return sorted({scenes(seed, episode)[0] for episode in range(episodes)})


def metaworld_expert() -> Labels:
    from crt_bridge.sim.expert import MetaWorldExpert

    expert = MetaWorldExpert()
    # Meta-World's expert is a function of the observation alone.
    return Labels(lambda task, state, episode, step: expert.action(task, state))


def libero_expert() -> Labels:
    from crt_bridge.sim.expert import LiberoExperts

    experts = LiberoExperts()  # one expert per (task, episode): it knows the skill it is in
    return Labels(experts.action, experts.waiting)


@dataclass(frozen=True)
class Recipe:
    """How one benchmark's episodes are collected; everything else is shared."""

    cameras: tuple[str, ...]  # --camera's default; the first is the policy's
    max_steps: int  # --max-steps's default
    repo_id: str  # --repo-id's default
    noisy_dims: int  # the executed action's floats that get DART noise
    make_expert: Callable[[], Labels]
    scene_of: Callable[[int, int], tuple[int, int]]
    refuse_test_scene: Callable[[tuple[int, int], str], None]
    simulator_options: dict = field(default_factory=dict)  # make_simulator's benchmark-specific keywords


RECIPES = {
    "metaworld": Recipe(cameras=("corner2",), max_steps=200, repo_id="crt/metaworld-expert", noisy_dims=4,
                        make_expert=metaworld_expert, scene_of=scene_of, refuse_test_scene=refuse_metaworld_test_scene),
    # LeRobot caps libero_10 episodes at 520 steps; the arm's 6 floats get noise, not the gripper.
    "libero_10": Recipe(cameras=("agentview", "wrist"), max_steps=520, repo_id="crt/libero-expert", noisy_dims=6,
                        make_expert=libero_expert, scene_of=libero_scene_of, refuse_test_scene=refuse_libero_test_scene,
                        simulator_options={"privileged_state": True, "render_quality": "fast"}),
}


def collect_task(task: str, *, episodes: int, seed: int, size: int, camera: str, noise: list[float],
                 max_steps: int) -> tuple[dict[str, np.ndarray], dict]:
    """``--format npz``: one Meta-World task's episodes as stacked arrays (every episode, failed ones too)."""
    recipe = RECIPES["metaworld"]
    expert = recipe.make_expert()
    sim = make_simulator(task, seed=seed, width=size, height=size, cameras=[camera])
    rng = np.random.default_rng([seed, 7])
    images, states, actions, episode_ids = [], [], [], []
    successes = 0
    for episode in range(episodes):
        done = rollout(sim, expert, episode=episode, sigma=noise[episode % len(noise)], rng=rng, max_steps=max_steps,
                       noisy_dims=recipe.noisy_dims)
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


def task_episodes(task: str, recipe: Recipe, *, episodes: int, seed: int, size: int, cameras: list[str],
                  noise: list[float], max_steps: int, simulator_options: dict, gripper_lag: int = 0,
                  drift: float = 0.0):
    """``--format lerobot``: yields one task's expert episodes, each on its own scene, each with its
    own noise generators (seeded by the scene: the arm's, and the gripper lags' and the drift's
    apart, so that either leaves the arm's draws as they were), so an episode does not depend on the
    ones before.
    ``simulator_options``: the recipe's, with this collection's settings (the camera placement)."""
    expert = recipe.make_expert()
    sim = make_simulator(task, seed=seed, width=size, height=size, cameras=cameras, **simulator_options)
    try:
        for episode in range(episodes):
            scene = recipe.scene_of(seed, episode)
            rng = np.random.default_rng([*scene, 7])
            yield rollout(sim, expert, episode=episode, sigma=noise[episode % len(noise)], rng=rng,
                          max_steps=max_steps, noisy_dims=recipe.noisy_dims, scene=scene, gripper_lag=gripper_lag,
                          lag_rng=np.random.default_rng([*scene, 11]), drift=drift,
                          drift_rng=np.random.default_rng([*scene, 13]))
    finally:
        sim.close()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--task", action="append", required=True,
                   help="metaworld/<task>-v3 (or a bare <task>-v3) or libero_10/<0..9>; one benchmark per run")
    p.add_argument("--format", choices=FORMATS, default="npz",
                   help="npz folders (crt_pixel's) or a LeRobotDataset v3 (crt_pixel_mt's)")
    p.add_argument("--episodes", type=int, default=50, help="per task")
    p.add_argument("--seed", type=int, default=100,
                   help="scene seed (lerobot, Meta-World: the first, episode e uses seed + e // 50; LIBERO: the "
                   "fixture placements' seed); training seeds are 0-499")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--camera", action="append",
                   help="default corner2 (Meta-World) or agentview and wrist (LIBERO); lerobot takes several "
                   "(the first is the policy's), npz one")
    p.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3],
                   help="per-episode std of the executed-action noise, cycled (LIBERO: the arm's 6 floats)")
    p.add_argument("--max-steps", type=int, help="per episode; default 200 (Meta-World) or 520 (LIBERO)")
    p.add_argument("--gripper-lag", type=int, default=0, metavar="K",
                   help="LIBERO: after each flip of the expert's gripper command the executed one keeps its old "
                   "value for 0..K steps (drawn per flip), the labels the new one (default 0: none)")
    p.add_argument("--drift", type=float, default=0.0, metavar="B",
                   help="LIBERO: the executed hand's x and y pushed off the expert's aim by a bias held for 10-30 "
                   "steps, N(0, B) per axis, alternating with 10-30 steps of none; the labels stay the expert's "
                   "(default 0: none; 0.25 holds the hand about 2.5 cm off)")
    p.add_argument("--camera-placement", choices=sorted(CAMERA_PLACEMENTS),
                   help="lerobot, Meta-World: the XML's camera poses (default) or LeRobot's corner2, nearer the table "
                   "(crt_bridge.sim.camera_placements); recorded in collect.json")
    p.add_argument("--keep-failed", action="store_true",
                   help="lerobot: keep failed expert episodes (default: drop them, counted in collect.json)")
    p.add_argument("--per-task", action="store_true",
                   help="lerobot: one dataset per task in OUT/tasks/<task>/; the same command run again skips "
                   "the finished tasks and collects an unfinished one again (crt-vla-train reads the folder)")
    p.add_argument("--repo-id", help="lerobot: the dataset's repo id (default crt/metaworld-expert or "
                   "crt/libero-expert)")
    return p


def refuse_test_scenes(recipe: Recipe, seed: int, episodes: int) -> None:
    """Raises :class:`ReservedSeedRefused` if any episode's scene is one the test protocols keep."""
    for episode in range(episodes):
        recipe.refuse_test_scene(recipe.scene_of(seed, episode), WHO)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    tasks = resolve_tasks(args.task, None)
    try:
        benchmark = single_benchmark(tasks)
        if args.format == "npz" and benchmark != "metaworld":
            raise ValueError("--format npz is crt_pixel's, Meta-World only; LIBERO collects with --format lerobot")
        if args.per_task and args.format != "lerobot":
            raise ValueError("--per-task is --format lerobot's")
        if args.camera_placement is not None and (args.format != "lerobot" or benchmark != "metaworld"):
            raise ValueError("--camera-placement is for Meta-World's --format lerobot collections")
        if args.gripper_lag < 0:
            raise ValueError(f"--gripper-lag is a number of steps, 0 or more; got {args.gripper_lag}")
        if args.gripper_lag and (args.format != "lerobot" or benchmark != "libero_10"):
            raise ValueError("--gripper-lag is for LIBERO's --format lerobot collections (its expert can wait)")
        if not 0.0 <= args.drift <= 0.5:
            raise ValueError(f"--drift is a bias's scale in action units, 0 to 0.5 (5 cm off); got {args.drift}")
        if args.drift and (args.format != "lerobot" or benchmark != "libero_10"):
            raise ValueError("--drift is for LIBERO's --format lerobot collections")
        recipe = RECIPES[benchmark]
        if args.format == "lerobot":
            refuse_test_scenes(recipe, args.seed, args.episodes)
        else:
            refuse_test_seed(args.seed, WHO)
    except ReservedSeedRefused as err:
        print(err, file=sys.stderr)
        return 2
    except ValueError as err:  # MixedBenchmarks, an unknown benchmark, a format it does not take
        print(f"{WHO}: {err}", file=sys.stderr)
        return 2
    cameras = args.camera or list(recipe.cameras)
    max_steps = recipe.max_steps if args.max_steps is None else args.max_steps
    if args.format == "lerobot":
        return collect_lerobot(args, tasks, benchmark, recipe, cameras, max_steps,
                               argv=sys.argv[1:] if argv is None else argv)
    if len(cameras) != 1:
        print(f"{WHO}: --format npz records one camera", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"seed": args.seed, "size": args.size, "camera": cameras[0], "noise": args.noise, "tasks": []}
    for task in tasks:
        start = time.monotonic()
        arrays, info = collect_task(task, episodes=args.episodes, seed=args.seed, size=args.size,
                                    camera=cameras[0], noise=args.noise, max_steps=max_steps)
        np.savez(args.out / f"{task_slug(task)}.npz", **arrays)
        info["wall_s"] = round(time.monotonic() - start, 1)
        summary["tasks"].append(info)
        print(json.dumps(info), flush=True)
    (args.out / "collect.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def renderer_settings(recipe: Recipe) -> dict:
    """What draws a LIBERO collection's frames (its render quality and, in ``fast``, the version of
    the simplified meshes), so that resuming it under another renderer is refused, not mixed in.
    Meta-World renders with one fixed setting: nothing to record."""
    quality = recipe.simulator_options.get("render_quality")
    if quality is None:
        return {}
    from crt_bridge.sim import lean_meshes

    lean = {"visual_meshes": {"max_faces": lean_meshes.DEFAULT_MAX_FACES, "algorithm": lean_meshes.ALGORITHM}}
    return {"render_quality": quality} | (lean if quality == "fast" else {})


def collect_lerobot(args, tasks: list[str], benchmark: str, recipe: Recipe, cameras: list[str], max_steps: int,
                    argv: list[str]) -> int:
    """``--format lerobot``: one dataset of every task's episodes, or (``--per-task``) one per task."""
    repo_id = args.repo_id or recipe.repo_id
    settings = {"format": "lerobot", "benchmark": benchmark, "seed": args.seed,
                "scene_seeds": scene_seeds(args.seed, args.episodes, recipe.scene_of), "size": args.size,
                "cameras": cameras, "noise": args.noise, "max_steps": max_steps,
                "episodes_per_task": args.episodes, "keep_failed": args.keep_failed, "argv": argv}
    settings |= renderer_settings(recipe)
    if args.gripper_lag:  # absent at 0, so the collections made before the option still resume
        settings["gripper_lag"] = args.gripper_lag
    if args.drift:  # likewise
        settings["drift"] = args.drift
    options = dict(recipe.simulator_options)
    if benchmark == "metaworld":
        # Recorded, so that resuming under another view is refused rather than mixed in.
        settings["camera_placement"] = options["camera_placement"] = args.camera_placement or DEFAULT_PLACEMENT

    def episodes_of(task: str):
        return task_episodes(task, recipe, episodes=args.episodes, seed=args.seed, size=args.size, cameras=cameras,
                             noise=args.noise, max_steps=max_steps, simulator_options=options,
                             gripper_lag=args.gripper_lag, drift=args.drift)

    common = {"repo_id": repo_id, "cameras": cameras, "size": args.size, "benchmark": benchmark,
              "keep_failed": args.keep_failed, "progress": print}
    try:
        if args.per_task:
            write_per_task(args.out, tasks, episodes_of, settings={**settings, "repo_id": repo_id}, **common)
        else:
            write_lerobot(args.out, (episode for task in tasks for episode in episodes_of(task)), settings=settings,
                          **common)
    except (DatasetExists, CollectionMismatch) as err:
        print(f"{WHO}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
