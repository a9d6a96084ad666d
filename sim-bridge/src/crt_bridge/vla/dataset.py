"""Expert demonstrations as a LeRobotDataset v3, written and read with LeRobot's own classes.

Written by ``crt-vla-collect --format lerobot`` through ``LeRobotDataset.create`` / ``add_frame``
/ ``save_episode`` / ``finalize``, so anything that reads LeRobot datasets (``LeRobotDataset(repo_id,
root=...)``, its DataLoader, ``lerobot-train --dataset.root``) reads it. Per frame:

- ``observation.images.<camera>``: uint8 ``(H, W, 3)``, stored as PNG images (lossless, so what
  is read back is what the simulator rendered; the frames are small, and no video codec is needed);
- ``observation.state``: Meta-World's proprioception, hand xyz + gripper (float32, 4);
- ``action``: the scripted expert's clean action, the label (float32, 4, in [-1, 1]);
- ``task``: the instruction the bus frame carries (``MetaWorldSim.instruction``, ``"drawer close"``).

Beside LeRobot's own ``meta/`` the root holds ``collect.json``: the settings, per task the
episodes attempted, kept and dropped, and per episode its scene, noise, steps and outcome.

:func:`load_training_arrays` reads a dataset back for ``crt-vla-train``: opened with
``LeRobotDataset`` (its metadata, episode boundaries and task strings), the columns decoded once
into memory.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crt_bridge.vla.collect import Episode
from crt_bridge.vla.features import IMAGE_PREFIX, STATE_KEY

ACTION_KEY = "action"
# Meta-World's control rate (frame_skip 5 x 2.5 ms), as LeRobot's MetaworldEnv declares it.
FPS = 80
ROBOT_TYPE = "sawyer"
PROVENANCE = "collect.json"
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "grip"]


class DatasetExists(FileExistsError):
    """LeRobot creates a dataset in a new folder only."""


def features(cameras: list[str], size: int) -> dict[str, dict]:
    """The dataset's LeRobot feature declaration."""
    out = {f"{IMAGE_PREFIX}{camera}": {"dtype": "image", "shape": (size, size, 3),
                                       "names": ["height", "width", "channels"]} for camera in cameras}
    out[STATE_KEY] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    out[ACTION_KEY] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    return out


def is_lerobot_dataset(path: Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


def _quiet_datasets() -> None:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import datasets

    datasets.disable_progress_bars()  # a progress bar per saved episode otherwise


def write_lerobot(root: Path, episodes: Iterable[Episode], *, repo_id: str, cameras: list[str], size: int,
                  keep_failed: bool = False, settings: dict | None = None,
                  progress: Callable[[str], None] | None = None) -> dict:
    """Writes ``episodes`` into a new LeRobotDataset at ``root``; returns the provenance written
    to ``root/collect.json``. A failed episode is dropped (and counted) unless ``keep_failed``."""
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise DatasetExists(f"{root} exists and is not empty; LeRobot writes a dataset into a new folder")
    if root.exists():
        root.rmdir()
    _quiet_datasets()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset.create(repo_id, fps=FPS, root=root, features=features(cameras, size),
                                    robot_type=ROBOT_TYPE, use_videos=False)
    tasks: dict[str, dict] = {}
    records = []
    started = last = time.monotonic()
    try:
        for episode in episodes:
            rolled_out = time.monotonic()
            task = tasks.setdefault(episode.task, {"task": episode.task, "instruction": episode.instruction,
                                                   "attempted": 0, "kept": 0, "dropped": 0, "failed": 0,
                                                   "frames": 0, "wall_s": 0.0})
            task["attempted"] += 1
            task["failed"] += not episode.success
            kept = episode.success or keep_failed
            record = {"task": episode.task, "scene": list(episode.scene) if episode.scene else None,
                      "sigma": episode.sigma, "steps": episode.steps, "success": episode.success,
                      "episode_index": dataset.meta.total_episodes if kept else None,
                      "rollout_s": round(rolled_out - last, 2)}
            if kept:
                for step in range(episode.steps):
                    frame = {f"{IMAGE_PREFIX}{camera}": episode.images[camera][step] for camera in cameras}
                    frame[STATE_KEY] = episode.states[step]
                    frame[ACTION_KEY] = episode.actions[step]
                    frame["task"] = episode.instruction
                    dataset.add_frame(frame)
                dataset.save_episode()
                task["kept"] += 1
                task["frames"] += episode.steps
            else:
                task["dropped"] += 1
            now = time.monotonic()
            record["write_s"] = round(now - rolled_out, 2)
            task["wall_s"] = round(task["wall_s"] + now - last, 1)
            last = now
            records.append(record)
            if progress:
                progress(json.dumps({**record, "elapsed_s": round(now - started, 1)}))
    finally:
        dataset.finalize()
    provenance = {**(settings or {}), "repo_id": repo_id, "fps": FPS, "robot_type": ROBOT_TYPE,
                  "features": sorted(features(cameras, size)),
                  "episodes": dataset.meta.total_episodes, "frames": dataset.meta.total_frames,
                  "dropped": sum(t["dropped"] for t in tasks.values()),
                  "wall_s": round(time.monotonic() - started, 1),
                  "tasks": list(tasks.values()), "episode_log": records}
    (root / PROVENANCE).write_text(json.dumps(provenance, indent=2) + "\n")
    return provenance


@dataclass
class TrainingArrays:
    """A dataset in memory: per frame the image (uint8 ``[N, 3, H, W]``), state, action, episode
    index and task (an index into ``instructions``)."""

    images: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    task_ids: np.ndarray
    instructions: list[str]
    camera: str
    size: int
    meta: dict


def load_training_arrays(root: Path, camera: str | None = None, batch: int = 2048) -> TrainingArrays:
    """Opens ``root`` with ``LeRobotDataset`` and decodes its frames once: the image of ``camera``
    (default: the dataset's first camera), ``observation.state``, ``action``, episode and task."""
    _quiet_datasets()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    dataset = LeRobotDataset(info.get("repo_id", "crt/local"), root=root)
    image_keys = dataset.meta.image_keys
    if not image_keys:
        raise ValueError(f"{root} has no image feature")
    key = f"{IMAGE_PREFIX}{camera}" if camera else image_keys[0]
    if key not in image_keys:
        raise ValueError(f"{root} has no {key}; its cameras are {image_keys}")
    height, width, _ = dataset.meta.features[key]["shape"]
    if height != width:
        raise ValueError(f"{key} is {height}x{width}; the pixel policies take square images")
    columns = dataset.hf_dataset.with_format("numpy", columns=[key, STATE_KEY, ACTION_KEY, "episode_index",
                                                               "task_index"])
    n = len(columns)
    images = np.empty((n, 3, height, width), dtype=np.uint8)
    parts: dict[str, list[np.ndarray]] = {STATE_KEY: [], ACTION_KEY: [], "episode_index": [], "task_index": []}
    for start in range(0, n, batch):
        rows = columns[start:start + batch]
        images[start:start + len(rows[ACTION_KEY])] = np.asarray(rows[key]).transpose(0, 3, 1, 2)
        for name in parts:
            parts[name].append(np.asarray(rows[name]))
    tasks = dataset.meta.tasks  # DataFrame indexed by the task string, column task_index
    by_index = {int(index): str(name) for name, index in zip(tasks.index, tasks["task_index"], strict=True)}
    instructions = sorted(by_index.values())
    ours = np.zeros(max(by_index) + 1, dtype=np.int64)  # the dataset's task_index -> ours (sorted)
    for index, name in by_index.items():
        ours[index] = instructions.index(name)
    task_ids = ours[np.concatenate(parts["task_index"]).astype(np.int64)]
    provenance = root / PROVENANCE
    meta = {"root": str(root), "repo_id": dataset.repo_id, "frames": n, "episodes": dataset.meta.total_episodes,
            "camera": key[len(IMAGE_PREFIX):], "size": height,
            "collect": json.loads(provenance.read_text()) if provenance.is_file() else None}
    if meta["collect"]:
        meta["collect"].pop("episode_log", None)
    return TrainingArrays(images, np.concatenate(parts[STATE_KEY]).astype(np.float32),
                          np.concatenate(parts[ACTION_KEY]).astype(np.float32),
                          np.concatenate(parts["episode_index"]).astype(np.int64), task_ids, instructions,
                          key[len(IMAGE_PREFIX):], height, meta)
