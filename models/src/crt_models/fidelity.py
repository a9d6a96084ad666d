"""Action fidelity: how far a restorer leaves the policy's action from the one it takes on the
clean frame. PSNR ranks restorers by pixels; the policy does not act on pixels but on what it reads
from them, and a restoration can score higher PSNR while moving the action more than the damage did.

    fidelity(corruption, restorer) = mean over frames |a(restored) - a(clean)|  /  mean |a(clean)|

(lower is better; 0 for the identity on clean frames). ``a(x)`` is the policy's first action on
frame ``x`` after a reset, through the policy's own pre- and post-processors: the same code path
as ``crt-vla`` (:class:`crt_bridge.vla.policy.Actor`), so any LeRobot policy works by its path. The
state and instruction of each frame come from the paired set's copy of its clean set's index
(``OUT/clean/index.jsonl``, ``episodes.jsonl``), which ``crt-corrupt --pairs`` links in.

A policy that reads several cameras (LIBERO's agentview and wrist) is shown one step's frames of
every camera at once, each corrupted and restored, as in the loop; its "frame" above is that step.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .data import Pair


def frame_context(root: str | Path) -> dict[tuple, tuple[list[float], str]]:
    """(task, episode, step, camera) -> (state, instruction) for every frame of a paired set."""
    clean = Path(root) / "clean"
    index = clean / "index.jsonl"
    if not index.is_file():
        raise FileNotFoundError(f"{root} carries no clean/index.jsonl: make it with crt-corrupt --pairs "
                                "(it links the clean set's index in)")
    instructions = {}
    if (clean / "episodes.jsonl").is_file():
        for line in (clean / "episodes.jsonl").read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                instructions[(row["task"], row["episode"])] = row.get("instruction", "")
    context = {}
    for line in index.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        if "state" not in row:
            raise ValueError(f"{index}: frames without a state (a clean set from before states were recorded): "
                             "record it again with crt-dataset")
        key = (row["task"], row["episode"], row["step"], row["camera"])
        context[key] = (row["state"], instructions.get((row["task"], row["episode"]), ""))
    return context


class PolicyProbe:
    """A LeRobot policy by its path, asked for its first action on single frames."""

    def __init__(self, path: str, camera_map: dict[str, str] | None = None):
        from crt_bridge.vla.policy import Actor, load_policy

        self.path = path
        self.actor = Actor(load_policy(path, camera_map=camera_map))
        self._contexts: dict[Path, dict] = {}

    def context(self, pair: Pair) -> tuple[list[float], str]:
        """The state and instruction of ``pair``'s frame, from its paired set's clean index."""
        if pair.root not in self._contexts:
            self._contexts[pair.root] = frame_context(pair.root)
        return self._contexts[pair.root][(pair.task, pair.episode, pair.step, pair.camera)]

    def action(self, pair: Pair, image: np.ndarray) -> np.ndarray:
        """The policy's action on ``image`` standing in for ``pair``'s frame (its state, its task)."""
        return self.step_action([pair], [image])

    def step_action(self, frames: list[Pair], images: list[np.ndarray]) -> np.ndarray:
        """The policy's action on ``images`` standing in for one step's ``frames``, one per camera
        (the step's state and task, from the first)."""
        state, instruction = self.context(frames[0])
        by_camera = {pair.camera: image for pair, image in zip(frames, images, strict=True)}
        return self.actor.first_action(frames[0].task, instruction, by_camera, state)


class FidelityTally:
    """Sums of |a(restored) - a(clean)| and |a(clean)| per (corruption, method)."""

    def __init__(self):
        self._moved: dict[tuple[str, str], float] = {}
        self._size: dict[tuple[str, str], float] = {}
        self._frames: dict[tuple[str, str], int] = {}

    def add(self, corruption: str, method: str, restored: np.ndarray, clean: np.ndarray) -> None:
        key = (corruption, method)
        self._moved[key] = self._moved.get(key, 0.0) + float(np.abs(restored - clean).mean())
        self._size[key] = self._size.get(key, 0.0) + float(np.abs(clean).mean())
        self._frames[key] = self._frames.get(key, 0) + 1

    def fidelity(self, corruption: str, method: str) -> float | None:
        key = (corruption, method)
        if not self._frames.get(key) or self._size[key] == 0:
            return None
        return self._moved[key] / self._size[key]

    def frames(self, corruption: str, method: str) -> int:
        return self._frames.get((corruption, method), 0)
