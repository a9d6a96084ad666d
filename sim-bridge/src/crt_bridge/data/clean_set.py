"""Clean frame sets: the folder every training set starts from, and its one writer.

A clean set is a plain folder::

    OUT/meta.json                                  what made it (benchmark, size, cameras, seed, ...)
    OUT/episodes.jsonl                             one line per kept episode (task, episode, steps, success)
    OUT/index.jsonl                                one line per image: task, episode, step, camera, path,
                                                   width, height, seed, and the step's state where known
    OUT/<task>/ep<episode>/<camera>/<step>.png     e.g. metaworld/reach-v3/ep000003/corner2/000012.png

``index.jsonl`` is what ``crt-corrupt --pairs`` reads to make a paired set (:mod:`crt_bridge.data.pairs`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
    # The simulator's state at each step (what the bus frame carries beside the images), so a
    # policy can be run on a set's frames offline; None where there is none.
    states: list[list[float]] | None = None


def set_meta(benchmark: str, source: str, tasks: list[str], width: int, height: int, cameras: list[str], seed: int,
             every: int) -> dict:
    """What ``meta.json`` says about a clean set: what made it, at which size, from which seed."""
    return {"benchmark": benchmark, "source": source, "tasks": tasks, "width": width, "height": height,
            "cameras": cameras, "seed": seed, "every": every}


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
                if episode.states is not None:
                    row["state"] = [round(float(v), 7) for v in episode.states[step]]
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
