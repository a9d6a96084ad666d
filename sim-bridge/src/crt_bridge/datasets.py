"""``crt-dataset``: clean frame sets from expert trajectories, and paired (corrupted, clean) sets.

    crt-dataset metaworld OUT --task reach-v3 --task drawer-close-v3 --episodes 2 --width 128
    crt-dataset metaworld OUT --benchmark mt50 --episodes 1            # every MT50 task, paper's 480²
    crt-dataset libero OUT --task 0 --episodes 2 --steps 120            # LIBERO-10, 360², both cameras
    crt-dataset pair OUT OUT-lines50 --corruption horizontal-lines:0.5 --seed 7

A clean set is a plain folder::

    OUT/meta.json                                  what made it (benchmark, size, cameras, seed, ...)
    OUT/episodes.jsonl                             one line per kept episode (task, episode, steps, success)
    OUT/index.jsonl                                one line per image: task, episode, step, camera, path, ...
    OUT/<task>/ep<episode>/<camera>/<step>.png     e.g. metaworld/reach-v3/ep000003/corner2/000012.png

Meta-World: the scripted expert of ``metaworld.policies`` drives each episode; only successful
episodes are kept (failed ones are tried again with the next episode id, up to ``--max-attempts``).
LIBERO-10: there is no scripted expert offline, so episodes start from the suite's init states and
a seeded scripted motion (piecewise-constant end-effector velocities pulled back towards the start
pose, with gripper opening and closing) moves the arm through the workspace; they are clean views of
the real scenes, not task demonstrations.

A paired set runs every image of a clean set through the Rust corruption engine (``crt-corrupt``,
the same engine corrupt-node runs) with the image's own episode, step and camera, and writes
``OUT/pairs.jsonl``: one line per pair (task, episode, step, camera, spec, seed, and the paths
``clean/<path>`` and ``corrupted/<path>`` relative to OUT; the clean image is hard-linked or copied
in, so a paired set stands alone).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crt_bridge.logs import setup_logging
from crt_bridge.sim import episode_rng

log = logging.getLogger("crt-dataset")

INDEX = "index.jsonl"
EPISODES = "episodes.jsonl"
META = "meta.json"
PAIRS = "pairs.jsonl"


def image_path(task: str, episode: int, camera: str, step: int) -> str:
    return f"{task}/ep{episode:06d}/{camera}/{step:06d}.png"


def write_png(path: Path, pixels: np.ndarray) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels).save(path, compress_level=1)


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def read_jsonl(path: Path) -> list[dict]:
    with open(path) as handle:
        return [json.loads(line) for line in handle if line.strip()]


@dataclass
class Episode:
    """An episode held in memory until it is known to be worth keeping."""

    task: str
    instruction: str
    episode: int
    images: list[dict[str, np.ndarray]]
    success: bool
    info: dict


class CleanSetWriter:
    """Writes kept episodes into a clean set folder; the index grows as episodes are kept."""

    def __init__(self, out: Path, meta: dict):
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        if (out / INDEX).exists():
            raise FileExistsError(f"{out} already holds a clean set ({INDEX}); pick a new folder")
        (out / META).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        self._index = open(out / INDEX, "w")  # noqa: SIM115  (closed in close())
        self._episodes = open(out / EPISODES, "w")  # noqa: SIM115
        self.images = 0
        self.kept = 0

    def keep(self, episode: Episode, seed: int, every: int) -> None:
        steps = range(0, len(episode.images), every)
        for step in steps:
            for camera, pixels in episode.images[step].items():
                rel = image_path(episode.task, episode.episode, camera, step)
                write_png(self.out / rel, pixels)
                height, width, _ = pixels.shape
                row = {
                    "task": episode.task,
                    "episode": episode.episode,
                    "step": step,
                    "camera": camera,
                    "path": rel,
                    "width": width,
                    "height": height,
                    "seed": seed,
                }
                self._index.write(json.dumps(row, sort_keys=True) + "\n")
                self.images += 1
        summary = {
            "task": episode.task,
            "instruction": episode.instruction,
            "episode": episode.episode,
            "seed": seed,
            "steps": len(episode.images) - 1,
            "success": episode.success,
            **episode.info,
        }
        self._episodes.write(json.dumps(summary, sort_keys=True) + "\n")
        self._index.flush()
        self._episodes.flush()
        self.kept += 1

    def close(self) -> None:
        self._index.close()
        self._episodes.close()


def expert_episode(sim, expert, episode: int, max_steps: int) -> Episode:
    """One Meta-World episode under the scripted expert, every observation's images kept."""
    obs = sim.reset(episode)
    images = [obs.images]
    success = False
    for _ in range(max_steps):
        obs = sim.step(expert.action(sim.task, obs.state))
        images.append(obs.images)
        if obs.success:
            success = True
            break
        if obs.truncated:
            break
    return Episode(sim.task, sim.instruction, episode, images, success, {"variation": sim.variation})


def record_metaworld(
    out: Path,
    tasks: list[str],
    *,
    episodes: int,
    seed: int,
    width: int,
    height: int,
    cameras: list[str] | None,
    every: int = 1,
    max_steps: int | None = None,
    max_attempts: int = 5,
) -> CleanSetWriter:
    from crt_bridge.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim

    expert = MetaWorldExpert()
    meta = {
        "benchmark": "metaworld",
        "source": "metaworld.policies scripted expert, successful episodes only",
        "tasks": tasks,
        "width": width,
        "height": height,
        "cameras": cameras or ["corner2"],
        "seed": seed,
        "every": every,
    }
    writer = CleanSetWriter(out, meta)
    episode_id = 0
    try:
        for task in tasks:
            sim = MetaWorldSim(task.removeprefix("metaworld/"), seed=seed, width=width, height=height, cameras=cameras)
            try:
                kept = 0
                attempts = 0
                while kept < episodes:
                    if attempts >= episodes * max_attempts:
                        raise RuntimeError(
                            f"{task}: the expert succeeded in only {kept} of {attempts} episodes; "
                            f"raise --max-steps or --max-attempts"
                        )
                    episode = expert_episode(sim, expert, episode_id, max_steps or sim.max_steps)
                    attempts += 1
                    episode_id += 1
                    if episode.success:
                        writer.keep(episode, seed, every)
                        kept += 1
                    else:
                        log.info("%s episode %d: expert failed, dropped", task, episode.episode)
            finally:
                sim.close()
            log.info("%s: kept %d episodes of %d", task, kept, attempts)
    finally:
        writer.close()
    return writer


class WorkspaceSweep:
    """Seeded scripted arm motion for LIBERO (7-D OSC deltas): piecewise-constant velocities,
    pulled back towards the start pose so the arm roams the workspace and stays in it."""

    def __init__(self, seed: int, episode: int, segment_steps: tuple[int, int] = (8, 20), pull: float = 4.0):
        self._rng = episode_rng(seed, episode)
        self._segment = segment_steps
        self._pull = pull
        self._left = 0
        self._velocity = np.zeros(6)
        self._gripper = -1.0
        self._start: np.ndarray | None = None

    def action(self, state: np.ndarray) -> np.ndarray:
        position = np.asarray(state[:3], dtype=np.float64)
        if self._start is None:
            self._start = position.copy()
        if self._left == 0:
            self._left = int(self._rng.integers(self._segment[0], self._segment[1] + 1))
            self._velocity = np.concatenate([self._rng.uniform(-0.8, 0.8, 3), self._rng.uniform(-0.15, 0.15, 3)])
            self._gripper = float(self._rng.choice([-1.0, 1.0]))
        self._left -= 1
        translation = self._velocity[:3] - self._pull * (position - self._start)
        action = np.concatenate([np.clip(translation, -1, 1), self._velocity[3:], [self._gripper]])
        return action.astype(np.float32)


def record_libero(
    out: Path,
    indices: list[int],
    *,
    episodes: int,
    seed: int,
    width: int,
    height: int,
    cameras: list[str] | None,
    steps: int,
    every: int = 1,
) -> CleanSetWriter:
    from crt_bridge.sim.libero import CAMERAS, LiberoSim

    meta = {
        "benchmark": "libero_10",
        "source": "suite init states + seeded scripted workspace sweep (not task demonstrations)",
        "tasks": [f"libero_10/{index}" for index in indices],
        "width": width,
        "height": height,
        "cameras": cameras or list(CAMERAS),
        "seed": seed,
        "every": every,
        "steps": steps,
    }
    writer = CleanSetWriter(out, meta)
    episode_id = 0
    try:
        for index in indices:
            sim = LiberoSim(str(index), seed=seed, width=width, height=height, cameras=cameras)
            try:
                for _ in range(episodes):
                    obs = sim.reset(episode_id)
                    motion = WorkspaceSweep(seed, episode_id)
                    images = [obs.images]
                    for _ in range(steps):
                        obs = sim.step(motion.action(obs.state))
                        images.append(obs.images)
                    info = {"init_state": sim.init_state_index}
                    writer.keep(Episode(sim.task, sim.instruction, episode_id, images, obs.success, info), seed, every)
                    episode_id += 1
            finally:
                sim.close()
    finally:
        writer.close()
    return writer


def default_crt_corrupt() -> str:
    """``$CRT_CORRUPT``, else ``crt-corrupt`` on PATH, else the workspace's target/debug build."""
    if os.environ.get("CRT_CORRUPT"):
        return os.environ["CRT_CORRUPT"]
    found = shutil.which("crt-corrupt")
    if found:
        return found
    for parent in Path(__file__).resolve().parents:
        candidate = parent / "target" / "debug" / "crt-corrupt"
        if candidate.exists():
            return str(candidate)
    raise FileNotFoundError("crt-corrupt not found: build it (cargo build -p crt-corruption) or set CRT_CORRUPT")


def _corrupt_one(binary: str, spec: str, seed: int, row: dict, source: Path, target: Path) -> None:
    command = [binary, "--corruption", spec, "--seed", str(seed), "--episode", str(row["episode"])]
    command += ["--step", str(row["step"]), "--camera", row["camera"], str(source), str(target)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    if result.returncode != 0:
        raise RuntimeError(f"crt-corrupt failed on {row['path']}: {result.stderr.strip()}")


def build_pairs(clean: Path, out: Path, *, spec: str, seed: int, binary: str | None = None, jobs: int = 0) -> int:
    """Corrupts every image of the clean set ``clean`` into ``out``; returns the pair count.

    One ``crt-corrupt`` call per image with the image's own (episode, step, camera), so the draws
    are the ones corrupt-node makes for that frame on the bus. (Its directory mode numbers frames
    by file order, which would not match steps when a set keeps every k-th step.)
    """
    index_path = clean / INDEX
    if not index_path.exists():
        raise FileNotFoundError(f"{clean} is not a clean set: {INDEX} is missing (make one with crt-dataset metaworld)")
    binary = binary or default_crt_corrupt()
    out.mkdir(parents=True, exist_ok=True)
    if (out / PAIRS).exists():
        raise FileExistsError(f"{out} already holds a paired set ({PAIRS}); pick a new folder")
    rows = read_jsonl(index_path)
    for row in rows:
        # The clean image travels with the set (a hard link where it can), so the set stands alone.
        for folder in ("clean", "corrupted"):
            (out / folder / row["path"]).parent.mkdir(parents=True, exist_ok=True)
        clean_copy = out / "clean" / row["path"]
        if not clean_copy.exists():
            try:
                os.link(clean / row["path"], clean_copy)
            except OSError:
                shutil.copyfile(clean / row["path"], clean_copy)
    # A bounded pool: at most `jobs` crt-corrupt processes at a time.
    workers = jobs or os.cpu_count() or 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [
            pool.submit(_corrupt_one, binary, spec, seed, row, clean / row["path"], out / "corrupted" / row["path"])
            for row in rows
        ]
        for future in futures:
            future.result()
    with open(out / PAIRS, "w") as pairs:
        for row in rows:
            pair = {
                **{key: row[key] for key in ("task", "episode", "step", "camera", "width", "height")},
                "clean": f"clean/{row['path']}",
                "corrupted": f"corrupted/{row['path']}",
                "spec": spec,
                "seed": seed,
            }
            pairs.write(json.dumps(pair, sort_keys=True) + "\n")
    meta = {"clean_set": str(clean.resolve()), "spec": spec, "seed": seed, "pairs": len(rows)}
    (out / META).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return len(rows)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crt-dataset", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    mw = sub.add_parser("metaworld", help="clean frames of successful scripted-expert episodes")
    mw.add_argument("out", type=Path)
    mw.add_argument("--task", action="append", default=[], help="MT50 task name (repeatable)")
    mw.add_argument("--benchmark", choices=("mt50",), help="every MT50 task")
    mw.add_argument("--max-attempts", type=int, default=5, help="give up after episodes x this many tries per task")
    lib = sub.add_parser("libero", help="clean frames of LIBERO-10 scenes under a scripted workspace sweep")
    lib.add_argument("out", type=Path)
    lib.add_argument("--task", action="append", type=int, default=[], help="LIBERO-10 task index (default: all 10)")
    lib.add_argument("--steps", type=int, default=100, help="control steps per episode")
    for command, size in ((mw, 480), (lib, 360)):
        command.add_argument("--episodes", type=int, default=1, help="episodes (kept) per task")
        command.add_argument("--seed", type=int, default=0)
        command.add_argument("--width", type=int, default=size)
        command.add_argument("--height", type=int, help="default: as --width")
        command.add_argument("--camera", action="append", help="camera (repeatable)")
        command.add_argument("--every", type=int, default=1, help="keep every k-th step")
        command.add_argument("--max-steps", type=int, help="episode step cap (Meta-World)")
    pair = sub.add_parser("pair", help="corrupt a clean set through crt-corrupt into a paired set")
    pair.add_argument("clean", type=Path)
    pair.add_argument("out", type=Path)
    pair.add_argument("--corruption", required=True, help="corruption spec, e.g. horizontal-lines:0.5")
    pair.add_argument("--seed", type=int, default=0)
    pair.add_argument("--crt-corrupt", help="path of the crt-corrupt binary (default: CRT_CORRUPT, PATH, target/)")
    pair.add_argument("--jobs", type=int, default=0, help="crt-corrupt processes at once (default: CPU count)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    setup_logging(log.name)
    try:
        if args.command == "pair":
            count = build_pairs(
                args.clean, args.out, spec=args.corruption, seed=args.seed, binary=args.crt_corrupt, jobs=args.jobs
            )
            print(json.dumps({"pairs": count, "out": str(args.out)}))
            return 0
        if args.episodes < 1 or args.every < 1:
            raise ValueError("--episodes and --every must be at least 1")
        height = args.height or args.width
        if args.command == "metaworld":
            from crt_bridge.sim import resolve_tasks

            tasks = resolve_tasks(args.task, args.benchmark)
            writer = record_metaworld(
                args.out,
                tasks,
                episodes=args.episodes,
                seed=args.seed,
                width=args.width,
                height=height,
                cameras=args.camera,
                every=args.every,
                max_steps=args.max_steps,
                max_attempts=args.max_attempts,
            )
        else:
            writer = record_libero(
                args.out,
                args.task or list(range(10)),
                episodes=args.episodes,
                seed=args.seed,
                width=args.width,
                height=height,
                cameras=args.camera,
                steps=args.steps,
                every=args.every,
            )
        print(json.dumps({"episodes": writer.kept, "images": writer.images, "out": str(args.out)}))
        return 0
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError) as err:
        print(f"crt-dataset: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
