"""Corrupted copies of a policy's training frames, for the augmentation twin (issue #14): the policy a
user would train instead of putting a CRT in front of it.

The corruptions are the Rust engine's (the one corrupt-node runs), through ``crt-corrupt --pairs``:
the frames are written out as clean sets, one per corruption, and corrupted as the frames they are
(episode, step, camera), so each draw is the one corrupt-node would make for that frame and an
episode keeps its per-episode artifacts (the drops, the lines) from step to step, as in the closed
loop. Every episode gets one of the corruptions (the ``i``-th of a task's episodes the ``i % 5``-th),
so each task is seen under each corruption on a fifth of its episodes.

The copy is made once per training run and kept (``corrupted.npy`` and ``corrupted.json`` in the
run's folder), so a resumed run reads it back instead of making it again; one made from other data,
corruptions or seed is refused.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crt_bridge.eval.table import PAPER_CORRUPTIONS as TABLE_COLUMNS

# The paper's five, at the paper's parameters (Table I's columns).
PAPER_CORRUPTIONS = tuple(spec for spec, _ in TABLE_COLUMNS)
COPY = "corrupted.npy"
RECORD = "corrupted.json"


class StaleCopy(ValueError):
    """The kept copy was made from other frames, corruptions or seed."""


@dataclass(frozen=True)
class Frames:
    """What the copy is made from: uint8 images ``[N, 3, H, W]``, each frame's run-wide episode and
    task, and the camera the frames are from (it salts the engine's draws)."""

    images: np.ndarray
    episodes: np.ndarray
    task_ids: np.ndarray
    camera: str


def steps_within_episodes(episodes: np.ndarray) -> np.ndarray:
    """Each frame's step in its episode, the frames of an episode being consecutive and in order."""
    steps = np.zeros(len(episodes), dtype=np.int64)
    for i in range(1, len(episodes)):
        steps[i] = steps[i - 1] + 1 if episodes[i] == episodes[i - 1] else 0
    return steps


def corruption_of_episodes(frames: Frames, corruptions: tuple[str, ...]) -> dict[int, str]:
    """Episode -> its corruption: the ``i``-th episode of each task (in episode order) gets the
    ``i % len(corruptions)``-th."""
    assigned: dict[int, str] = {}
    for task in np.unique(frames.task_ids):
        for i, episode in enumerate(np.unique(frames.episodes[frames.task_ids == task])):
            assigned[int(episode)] = corruptions[i % len(corruptions)]
    return assigned


def fingerprint(frames: Frames, corruptions: tuple[str, ...], seed: int) -> dict:
    """What a kept copy must match: the frames (shape, a digest of a strided sample of the pixels,
    episodes), the corruptions and the seed."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(frames.images[:: max(1, len(frames.images) // 512)]).tobytes())
    digest.update(np.ascontiguousarray(frames.episodes).tobytes())
    return {"shape": list(frames.images.shape), "frames_sha256": digest.hexdigest(), "camera": frames.camera,
            "corruptions": list(corruptions), "seed": seed}


def corrupted_copy(frames: Frames, folder: Path, *, seed: int,
                   corruptions: tuple[str, ...] = PAPER_CORRUPTIONS) -> np.ndarray:
    """The frames, each corrupted with its episode's corruption (memory-mapped from
    ``folder/corrupted.npy``, made there first if it is not)."""
    folder = Path(folder)
    record = fingerprint(frames, corruptions, seed)
    if (folder / RECORD).exists():
        kept = json.loads((folder / RECORD).read_text())
        if {k: kept.get(k) for k in record} != record:
            differ = sorted(k for k in record if kept.get(k) != record[k])
            raise StaleCopy(f"{folder / COPY} was made from other {', '.join(differ)}; delete it to make a new one")
        return np.load(folder / COPY, mmap_mode="r")
    folder.mkdir(parents=True, exist_ok=True)
    assigned = corruption_of_episodes(frames, corruptions)
    copy = _make(frames, folder, seed=seed, assigned=assigned)
    partial = folder / (COPY + ".partial")
    with partial.open("wb") as handle:
        np.save(handle, copy)
    partial.rename(folder / COPY)
    record["episodes_per_corruption"] = {c: sum(1 for v in assigned.values() if v == c) for c in corruptions}
    (folder / RECORD).write_text(json.dumps(record, indent=2) + "\n")  # last: its presence means done
    return np.load(folder / COPY, mmap_mode="r")


def _make(frames: Frames, folder: Path, *, seed: int, assigned: dict[int, str]) -> np.ndarray:
    """Each frame corrupted with ``assigned[its episode]``, one ``crt-corrupt --pairs`` run per
    corruption."""
    from PIL import Image

    from crt_bridge.data.pairs import build_pairs

    work = folder / "work"
    shutil.rmtree(work, ignore_errors=True)
    steps = steps_within_episodes(frames.episodes)
    spec_of_frame = np.array([assigned[int(e)] for e in frames.episodes])
    height, width = frames.images.shape[2:]
    out = np.empty_like(frames.images)
    for k, spec in enumerate(dict.fromkeys(assigned.values())):
        members = np.flatnonzero(spec_of_frame == spec)
        clean = work / f"clean-{k}"
        lines = []
        for index in members:
            episode, step = int(frames.episodes[index]), int(steps[index])
            path = f"frames/ep{episode:06d}/{frames.camera}/{step:06d}.png"
            (clean / path).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(np.ascontiguousarray(frames.images[index].transpose(1, 2, 0))).save(clean / path,
                                                                                              compress_level=1)
            lines.append(json.dumps({"task": f"task-{int(frames.task_ids[index])}", "episode": episode, "step": step,
                                     "camera": frames.camera, "path": path, "width": width, "height": height}))
        (clean / "index.jsonl").write_text("\n".join(lines) + "\n")
        paired = work / f"pairs-{k}"
        build_pairs(clean, paired, spec=spec, seed=seed)
        where = {(int(frames.episodes[i]), int(steps[i])): int(i) for i in members}
        pairs = [json.loads(line) for line in (paired / "pairs.jsonl").read_text().splitlines()]
        if len(pairs) != len(where):
            raise RuntimeError(f"crt-corrupt paired {len(pairs)} frames for {spec}, given {len(where)}")
        for pair in pairs:
            image = np.asarray(Image.open(paired / pair["corrupted"]).convert("RGB"))
            out[where[(pair["episode"], pair["step"])]] = image.transpose(2, 0, 1)
    shutil.rmtree(work, ignore_errors=True)
    return out


def mix(clean: np.ndarray, corrupted: np.ndarray, idx: np.ndarray, *, share: float, seed: int, epoch: int,
        step: int) -> np.ndarray:
    """The images of batch ``idx``: each sample its corrupted copy with probability ``share``, drawn from
    (seed, epoch, step) alone, so a resumed run draws what an uninterrupted one would."""
    pick = np.random.default_rng([seed, epoch, step]).random(len(idx)) < share
    images = clean[idx]
    if pick.any():
        images[pick] = corrupted[idx[pick]]
    return images
