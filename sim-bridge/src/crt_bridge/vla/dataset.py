"""Expert demonstrations as a LeRobotDataset v3, written and read with LeRobot's own classes.

Written by ``crt-vla-collect --format lerobot`` through ``LeRobotDataset.create`` / ``add_frame``
/ ``save_episode`` / ``finalize``, so anything that reads LeRobot datasets (``LeRobotDataset(repo_id,
root=...)``, its DataLoader, ``lerobot-train --dataset.root``) reads it. One dataset holds one
benchmark (:data:`SPECS`: its rate, robot, state and action); per frame:

- ``observation.images.<camera>``: uint8 ``(H, W, 3)``, stored as PNG images (lossless, so what
  is read back is what the policy was shown; the frames are small, and no video codec is needed);
- ``observation.state``: the proprioception in LeRobot's layout (:func:`crt_bridge.vla.features.proprio_state`):
  Meta-World hand xyz + gripper (float32, 4), LIBERO end-effector xyz + axis-angle + the two
  finger joints (float32, 8);
- ``action``: the scripted expert's clean action, the label (float32, in [-1, 1]; Meta-World 4,
  LIBERO 7);
- ``task``: the instruction the bus frame carries (``"drawer close"``).

Beside LeRobot's own ``meta/`` the root holds ``collect.json``: the settings, per task the
episodes attempted, kept and dropped, and per episode its scene, noise, steps and outcome.

A per-task collection (:func:`write_per_task`, ``crt-vla-collect --per-task``) is a folder of such
datasets, ``OUT/tasks/<task>/``, one per task, each marked finished once its task is done;
``OUT/collect.json`` records the settings, so the same command run again carries on where a stopped
run left off, and another command is refused.

:func:`load_training_arrays` reads a dataset, or a per-task collection, back for ``crt-vla-train``:
opened with ``LeRobotDataset`` (its metadata, episode boundaries and task strings), the columns
decoded once into memory.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from crt_bridge.sim.camera_placements import DEFAULT_PLACEMENT
from crt_bridge.vla.features import IMAGE_PREFIX, STATE_KEY

if TYPE_CHECKING:
    from crt_bridge.vla.collect import Episode

ACTION_KEY = "action"
PROVENANCE = "collect.json"
# A per-task collection: its datasets' folder, and the file a task's dataset gets once it is complete
# (written after its collect.json, so a stop while writing that leaves the task unfinished).
PER_TASK = "per-task"
TASKS_DIR = "tasks"
FINISHED = "finished"


@dataclass(frozen=True)
class DatasetSpec:
    """What a benchmark's dataset declares besides its cameras."""

    fps: int
    robot_type: str
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]


SPECS = {
    # Meta-World's control rate (frame_skip 5 x 2.5 ms), as LeRobot's MetaworldEnv declares it.
    "metaworld": DatasetSpec(80, "sawyer", ("hand_x", "hand_y", "hand_z", "gripper"), ("dx", "dy", "dz", "grip")),
    # robosuite's 20 Hz control. The state's rotation is the end effector's axis-angle; the fingers
    # are robosuite's finger_joint1 (left) and finger_joint2 (right). The action is OSC_POSE's
    # position and axis-angle deltas and the gripper (-1 open, +1 close).
    "libero_10": DatasetSpec(
        20, "panda",
        ("eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
         "gripper_left", "gripper_right"),
        ("dx", "dy", "dz", "drx", "dry", "drz", "grip"),
    ),
}


class DatasetExists(FileExistsError):
    """LeRobot creates a dataset in a new folder only."""


class MixedBenchmarks(ValueError):
    """One dataset holds one benchmark: its state, action, rate and robot are the benchmark's."""


class CollectionMismatch(ValueError):
    """A per-task collection carried on with other settings than it was started with."""


def task_benchmark(task: str) -> str:
    """``libero_10/5`` -> ``libero_10``; refuses a benchmark without a :data:`SPECS` entry."""
    benchmark = task.partition("/")[0]
    if benchmark not in SPECS:
        raise ValueError(f"no dataset layout for task {task!r}; known benchmarks: {', '.join(SPECS)}")
    return benchmark


def single_benchmark(tasks: Iterable[str]) -> str:
    """The one benchmark of ``tasks``; :class:`MixedBenchmarks` when they come from several."""
    by_benchmark: dict[str, list[str]] = {}
    for task in tasks:
        by_benchmark.setdefault(task_benchmark(task), []).append(task)
    if len(by_benchmark) != 1:
        groups = "; ".join(f"{name}: {', '.join(names)}" for name, names in by_benchmark.items())
        raise MixedBenchmarks(f"one dataset holds one benchmark's tasks (their state and action differ); got {groups}"
                              " — collect each benchmark into its own dataset")
    return next(iter(by_benchmark))


def features(spec: DatasetSpec, cameras: list[str], size: int) -> dict[str, dict]:
    """The dataset's LeRobot feature declaration."""
    out = {f"{IMAGE_PREFIX}{camera}": {"dtype": "image", "shape": (size, size, 3),
                                       "names": ["height", "width", "channels"]} for camera in cameras}
    out[STATE_KEY] = {"dtype": "float32", "shape": (len(spec.state_names),), "names": list(spec.state_names)}
    out[ACTION_KEY] = {"dtype": "float32", "shape": (len(spec.action_names),), "names": list(spec.action_names)}
    return out


def is_lerobot_dataset(path: Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


def task_slug(task: str) -> str:
    """A task's name as a file or folder name: ``libero_10/5`` -> ``libero_10__5``."""
    return task.replace("/", "__")


def task_root(out: Path, task: str) -> Path:
    """Where a per-task collection keeps ``task``'s dataset."""
    return Path(out) / TASKS_DIR / task_slug(task)


def is_finished(root: Path) -> bool:
    return (Path(root) / FINISHED).is_file()


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def is_per_task_collection(path: Path) -> bool:
    record = _read_json(Path(path) / PROVENANCE)
    return bool(record) and record.get("layout") == PER_TASK


def quiet_datasets() -> None:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import datasets

    datasets.disable_progress_bars()  # a progress bar per saved episode otherwise


def write_lerobot(root: Path, episodes: Iterable[Episode], *, repo_id: str, cameras: list[str], size: int,
                  benchmark: str = "metaworld", keep_failed: bool = False, settings: dict | None = None,
                  progress: Callable[[str], None] | None = None) -> dict:
    """Writes ``episodes`` (all of ``benchmark``'s tasks) into a new LeRobotDataset at ``root``;
    returns the provenance written to ``root/collect.json``. A failed episode is dropped (and
    counted) unless ``keep_failed``."""
    root = Path(root)
    spec = SPECS[benchmark]
    if root.exists() and any(root.iterdir()):
        raise DatasetExists(f"{root} exists and is not empty; LeRobot writes a dataset into a new folder")
    if root.exists():
        root.rmdir()
    quiet_datasets()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset.create(repo_id, fps=spec.fps, root=root, features=features(spec, cameras, size),
                                    robot_type=spec.robot_type, use_videos=False)
    tasks: dict[str, dict] = {}
    records = []
    started = last = time.monotonic()
    try:
        for episode in episodes:
            if task_benchmark(episode.task) != benchmark:
                raise MixedBenchmarks(f"a {benchmark} dataset cannot hold an episode of {episode.task}")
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
            if episode.gripper_lags:
                record["gripper_lags"] = episode.gripper_lags
            if episode.drifts:
                record["drifts"] = episode.drifts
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
    provenance = {**(settings or {}), "repo_id": repo_id, "benchmark": benchmark, "fps": spec.fps,
                  "robot_type": spec.robot_type, "features": sorted(features(spec, cameras, size)),
                  "episodes": dataset.meta.total_episodes, "frames": dataset.meta.total_frames,
                  "dropped": sum(t["dropped"] for t in tasks.values()),
                  "wall_s": round(time.monotonic() - started, 1),
                  "tasks": list(tasks.values()), "episode_log": records}
    (root / PROVENANCE).write_text(json.dumps(provenance, indent=2) + "\n")
    return provenance


def write_per_task(out: Path, tasks: list[str], episodes_of: Callable[[str], Iterable[Episode]], *, repo_id: str,
                   cameras: list[str], size: int, benchmark: str, keep_failed: bool = False, settings: dict,
                   progress: Callable[[str], None] | None = None) -> dict[str, list[str]]:
    """A per-task collection at ``out``: ``task``'s episodes (``episodes_of(task)``, made only when
    the task is collected) into ``out/tasks/<task>/``, task after task, each marked finished when done.

    ``out`` new: the settings (all but ``argv``) and the tasks are recorded first. ``out`` a per-task
    collection with the same record: its finished tasks are skipped and an unfinished task's folder
    (a stopped run's) is deleted and collected again; another record is :class:`CollectionMismatch`.
    Returns the tasks skipped and collected."""
    out = Path(out)
    _claim_per_task(out, {"layout": PER_TASK, "tasks": list(tasks),
                          "settings": {k: v for k, v in settings.items() if k != "argv"}, "argv": settings.get("argv")})
    done: dict[str, list[str]] = {"skipped": [], "collected": []}
    for task in tasks:
        root = task_root(out, task)
        if is_finished(root):
            _report(progress, {"task": task, "skipped": f"finished before: {root}"})
            done["skipped"].append(task)
            continue
        if root.exists():
            # A stopped run's dataset: LeRobot cannot append to it safely, so the task starts over.
            _report(progress, {"task": task, "restarted": f"deleted the unfinished dataset {root}"})
            shutil.rmtree(root)
        write_lerobot(root, episodes_of(task), repo_id=repo_id, cameras=cameras, size=size, benchmark=benchmark,
                      keep_failed=keep_failed, settings=settings, progress=progress)
        (root / FINISHED).write_text(time.strftime("%Y-%m-%dT%H:%M:%S%z") + "\n")
        done["collected"].append(task)
    return done


def _report(progress: Callable[[str], None] | None, line: dict) -> None:
    if progress:
        progress(json.dumps(line))


def _claim_per_task(out: Path, record: dict) -> None:
    """Records ``record`` in a new ``out``, or checks that an existing collection was started with it."""
    before = _read_json(out / PROVENANCE)
    if before is None:
        if out.exists() and any(out.iterdir()):
            raise DatasetExists(f"{out} exists, is not empty and holds no per-task collection")
        out.mkdir(parents=True, exist_ok=True)
        (out / PROVENANCE).write_text(json.dumps(record, indent=2) + "\n")
        return
    if before.get("layout") != PER_TASK:
        raise DatasetExists(f"{out} holds one LeRobotDataset, not a per-task collection; collect into a new folder")
    was = {**before["settings"], "tasks": before["tasks"]}
    now = {**record["settings"], "tasks": record["tasks"]}
    differ = sorted(key for key in set(was) | set(now) if was.get(key) != now.get(key))
    if differ:
        changes = ", ".join(f"{k} {was.get(k)!r} -> {now.get(k)!r}" for k in differ)
        raise CollectionMismatch(f"{out} was started with other settings ({changes}); to carry on, run its own "
                                 f"command again ({before['argv']}), or collect into a new folder")


def finished_task_roots(out: Path) -> list[Path]:
    """A per-task collection's datasets, in its tasks' order; refuses one with a task not finished."""
    record = json.loads((Path(out) / PROVENANCE).read_text())
    roots = [task_root(out, task) for task in record["tasks"]]
    unfinished = [task for task, root in zip(record["tasks"], roots, strict=True) if not is_finished(root)]
    if unfinished:
        raise ValueError(f"{out}: task(s) {', '.join(unfinished)} not collected yet; run its command again "
                         f"to finish them ({record['argv']})")
    return roots


def dataset_roots(sources: list[Path]) -> list[Path]:
    """The datasets ``sources`` stand for, in reading order: a dataset itself, a per-task
    collection its tasks' datasets (all finished). One dataset given twice is refused."""
    if not sources:
        raise ValueError("no dataset given")
    roots = [path for source in map(Path, sources)
             for path in (finished_task_roots(source) if is_per_task_collection(source) else [source])]
    if len({path.resolve() for path in roots}) != len(roots):
        raise ValueError(f"a dataset is given twice: {[str(path) for path in roots]}")
    return roots


@dataclass
class TrainingArrays:
    """A dataset in memory: per frame each camera's image (``images[camera]``, uint8 ``[N, 3, H, W]``,
    the cameras in the order asked for), state, action, episode index and task (an index into
    ``instructions``)."""

    images: dict[str, np.ndarray]
    states: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    task_ids: np.ndarray
    instructions: list[str]
    cameras: tuple[str, ...]
    size: int
    meta: dict


def load_training_arrays(root: Path | list[Path], cameras: list[str] | None = None,
                         batch: int = 2048) -> TrainingArrays:
    """Opens ``root`` with ``LeRobotDataset`` and decodes its frames once: the images of ``cameras``
    (default: the dataset's first camera, the collector's first ``--camera``), ``observation.state``,
    ``action``, episode and task.

    ``root`` may be a per-task collection (:func:`write_per_task`), or a list of datasets and
    per-task collections (one collection grown by a later one with more tasks): their datasets are
    read one after another into one set of arrays, each dataset's episode indices following the
    ones before, the instructions one sorted vocabulary."""
    quiet_datasets()
    sources = [Path(path) for path in root] if isinstance(root, list) else [Path(root)]
    roots = dataset_roots(sources)
    collects = collection_records(sources)
    placement = single_camera_placement(sources, collects)
    datasets = [_open_dataset(path) for path in roots]
    cameras, size = _image_keys(datasets, roots, cameras)
    keys = [f"{IMAGE_PREFIX}{camera}" for camera in cameras]
    widths = {(d.meta.features[STATE_KEY]["shape"][0], d.meta.features[ACTION_KEY]["shape"][0]) for d in datasets}
    if len(widths) != 1:
        raise ValueError(f"{root}: its datasets differ in state or action width {sorted(widths)}")
    by_index = [_instructions_by_index(dataset) for dataset in datasets]
    instructions = sorted({name for names in by_index for name in names.values()})
    n = sum(len(dataset.hf_dataset) for dataset in datasets)
    images = {camera: np.empty((n, 3, size, size), dtype=np.uint8) for camera in cameras}
    parts: dict[str, list[np.ndarray]] = {STATE_KEY: [], ACTION_KEY: [], "episode_index": [], "task_index": []}
    start = episode_offset = 0
    for dataset, names in zip(datasets, by_index, strict=True):
        end = start + len(dataset.hf_dataset)
        into = {key: images[camera][start:end] for key, camera in zip(keys, cameras, strict=True)}
        columns = _decode_into(dataset, into, batch)
        ours = np.zeros(max(names) + 1, dtype=np.int64)  # the dataset's task_index -> ours (sorted)
        for index, name in names.items():
            ours[index] = instructions.index(name)
        parts[STATE_KEY].append(columns[STATE_KEY])
        parts[ACTION_KEY].append(columns[ACTION_KEY])
        parts["episode_index"].append(columns["episode_index"].astype(np.int64) + episode_offset)
        parts["task_index"].append(ours[columns["task_index"].astype(np.int64)])
        start = end
        episode_offset += dataset.meta.total_episodes
    for collect in filter(None, collects):
        collect.pop("episode_log", None)
    meta = {"root": str(sources[0]) if len(sources) == 1 else [str(source) for source in sources],
            "repo_id": datasets[0].repo_id, "frames": n, "episodes": episode_offset, "cameras": list(cameras),
            "size": size, "collect": collects[0] if len(sources) == 1 else collects}
    if placement is not None:
        meta["camera_placement"] = placement
    if len(roots) > 1:
        meta["datasets"] = [{"root": str(path), "frames": len(dataset.hf_dataset),
                             "episodes": dataset.meta.total_episodes} for path, dataset in zip(roots, datasets,
                                                                                              strict=True)]
    return TrainingArrays(images, np.concatenate(parts[STATE_KEY]).astype(np.float32),
                          np.concatenate(parts[ACTION_KEY]).astype(np.float32),
                          np.concatenate(parts["episode_index"]), np.concatenate(parts["task_index"]),
                          instructions, cameras, size, meta)


def collection_records(sources: list[Path]) -> list[dict | None]:
    """Each source's ``collect.json`` (None where it has none)."""
    return [_read_json(Path(source) / PROVENANCE) for source in sources]


def single_camera_placement(sources: list[Path], collects: list[dict | None]) -> str | None:
    """The one Meta-World camera placement the sources' collections (``collects``) used, None for
    LIBERO or no record; sources that mix placements are refused."""
    placements = camera_placements_of(collects)
    if len(placements) > 1:
        raise ValueError(f"{[str(s) for s in sources]} mix Meta-World camera placements {sorted(placements)}: one "
                         "policy learns one view")
    return placements.pop() if placements else None


def camera_placements_of(collects: list[dict | None]) -> set[str]:
    """The Meta-World camera placements a training set's collections used (empty for LIBERO or no
    record): one policy learns one, so more than one is refused by whoever reads the set."""
    return {camera_placement_of(collect) for collect in collects} - {None}


def camera_placement_of(collect: dict | None) -> str | None:
    """Where a Meta-World collection's camera stood (``collect.json``; collections from before the
    setting was recorded used the XML's pose, ``metaworld``); None for LIBERO or no record."""
    if not collect:
        return None
    settings = collect.get("settings", collect)  # a per-task collection nests its settings
    if settings.get("benchmark", "metaworld") != "metaworld":
        return None
    return settings.get("camera_placement", DEFAULT_PLACEMENT)


def _open_dataset(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((root / "meta" / "info.json").read_text())
    return LeRobotDataset(info.get("repo_id", "crt/local"), root=root)


def _image_keys(datasets: list, roots: list[Path], cameras: list[str] | None) -> tuple[tuple[str, ...], int]:
    """The cameras (default: the first dataset's first) and their (square) size, one size for all
    of them in every dataset."""
    shapes = set()
    for dataset, root in zip(datasets, roots, strict=True):
        image_keys = dataset.meta.image_keys
        if not image_keys:
            raise ValueError(f"{root} has no image feature")
        cameras = cameras or [image_keys[0][len(IMAGE_PREFIX):]]
        for camera in cameras:
            key = f"{IMAGE_PREFIX}{camera}"
            if key not in image_keys:
                raise ValueError(f"{root} has no {key}; its cameras are {image_keys}")
            shapes.add(tuple(dataset.meta.features[key]["shape"]))
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"a camera is named twice: {list(cameras)}")
    if len(shapes) != 1:
        raise ValueError(f"the images of {list(cameras)} differ in shape across the datasets: {sorted(shapes)}; "
                         "the pixel policies take one size")
    height, width, _ = shapes.pop()
    if height != width:
        raise ValueError(f"the images are {height}x{width}; the pixel policies take square images")
    return tuple(cameras), height


def _instructions_by_index(dataset) -> dict[int, str]:
    tasks = dataset.meta.tasks  # DataFrame indexed by the task string, column task_index
    return {int(index): str(name) for name, index in zip(tasks.index, tasks["task_index"], strict=True)}


def _decode_into(dataset, images: dict[str, np.ndarray], batch: int) -> dict[str, np.ndarray]:
    """Decodes ``dataset``'s frames in batches: each image key's images into ``images[key]``
    (``[N, 3, H, W]``), the other columns returned."""
    names = (STATE_KEY, ACTION_KEY, "episode_index", "task_index")
    columns = dataset.hf_dataset.with_format("numpy", columns=[*images, *names])
    parts: dict[str, list[np.ndarray]] = {name: [] for name in names}
    for start in range(0, len(columns), batch):
        rows = columns[start:start + batch]
        for key, out in images.items():
            out[start:start + len(rows[ACTION_KEY])] = np.asarray(rows[key]).transpose(0, 3, 1, 2)
        for name in names:
            parts[name].append(np.asarray(rows[name]))
    return {name: np.concatenate(values) for name, values in parts.items()}
