"""Simulators behind one small interface, so the bridge loop knows nothing about benchmarks.

A :class:`Simulator` is built with a run seed and resets to episode ``e`` deterministically: the same
(seed, episode) gives the same initial scene and, with the same actions, the same frames.
:func:`make_simulator` turns a task name (``metaworld/reach-v3``, ``libero_10/0``) into one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Observation:
    """What the simulator shows after a reset or a step.

    ``images`` maps camera name to an ``(H, W, 3)`` uint8 array, top row first, upright.
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    reward: float = 0.0
    success: bool = False
    # The simulator ended the episode by itself (e.g. its time limit).
    truncated: bool = False
    info: dict = field(default_factory=dict)
    # When the simulator produced it (Unix ns): the bridge's hop receive time.
    produced_unix_ns: int = field(default_factory=time.time_ns)


class Simulator(Protocol):
    task: str
    instruction: str
    cameras: tuple[str, ...]
    action_dim: int
    max_steps: int

    def reset(self, episode: int, scene: tuple[int, int] | None = None) -> Observation:
        """Episode ``episode``; ``scene`` = (scene seed, variation) picks its scene explicitly,
        else the scene is drawn from (run seed, episode)."""
        ...

    def step(self, action: np.ndarray) -> Observation: ...

    def goals_met(self) -> tuple[int, int] | None:
        """How many of the task's goal predicates hold now, of how many: how far a failed episode
        got (LIBERO's goals are conjunctions, e.g. two objects in the basket). None where the task
        has one success test and nothing in between (Meta-World)."""
        ...

    def close(self) -> None: ...


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator of every random choice an episode makes, from (run seed, episode)."""
    return np.random.default_rng([seed, episode])


RENDER_QUALITIES = ("default", "fast")


def make_simulator(
    task: str,
    *,
    seed: int,
    width: int,
    height: int,
    cameras: list[str] | None = None,
    render_quality: str | None = None,
    privileged_state: bool = False,
    camera_placement: str | None = None,
) -> Simulator:
    """Builds the simulator of ``task``: ``metaworld/<env-name>`` or ``libero_10/<index>``.

    ``render_quality`` (None: the simulator's default): LIBERO ``"default"`` (robosuite's settings,
    the frames the shipped LIBERO models were trained on) or ``"fast"``; Meta-World renders with
    the fast settings only, so it takes ``"fast"`` or None. ``privileged_state``: LIBERO's state
    goes on with the task's privileged scene (what its scripted expert reads,
    :mod:`crt_bridge.sim.libero_scene`); Meta-World's state is its full observation already.
    ``camera_placement`` (Meta-World only; None: the XML's poses): one of
    :data:`~crt_bridge.sim.camera_placements.CAMERA_PLACEMENTS`, e.g. ``"lerobot"``, LeRobot's corner2."""
    if render_quality not in (None, *RENDER_QUALITIES):
        raise ValueError(f"unknown render quality {render_quality!r}; expected one of: {', '.join(RENDER_QUALITIES)}")
    benchmark, _, name = task.partition("/")
    if benchmark == "metaworld":
        from crt_bridge.sim.metaworld import MetaWorldSim

        if render_quality == "default":
            raise ValueError("Meta-World renders with the fast settings only (--render-quality fast)")
        if privileged_state:
            raise ValueError("Meta-World's state is its full observation already: --privileged-state is for LIBERO")
        placement = {} if camera_placement is None else {"camera_placement": camera_placement}
        return MetaWorldSim(name, seed=seed, width=width, height=height, cameras=cameras, **placement)
    if benchmark == "libero_10":
        if camera_placement is not None:
            raise ValueError("a camera placement is Meta-World's: LIBERO's cameras stand where robosuite puts them")
        from crt_bridge.sim.libero import LiberoSim

        quality = {} if render_quality is None else {"render_quality": render_quality}
        return LiberoSim(name, seed=seed, width=width, height=height, cameras=cameras,
                         privileged_state=privileged_state, **quality)  # fmt: skip
    raise ValueError(f"unknown task {task!r}: expected metaworld/<task>-v3 or libero_10/<0..9>")


BENCHMARKS = ("mt50", "libero_10")
LIBERO_PREFIX = "libero_10/"


def is_libero(task: str) -> bool:
    """A LIBERO-10 task (``libero_10/<index>``); every other task name is Meta-World's."""
    return task.startswith(LIBERO_PREFIX)


def resolve_tasks(tasks: list[str], benchmark: str | None) -> list[str]:
    """Full task names from ``--task`` values (a bare ``reach-v3`` means Meta-World) or a benchmark."""
    resolved = [task if "/" in task else f"metaworld/{task}" for task in tasks]
    if benchmark == "mt50":
        from crt_bridge.sim.metaworld import mt50_tasks

        resolved += [f"metaworld/{name}" for name in mt50_tasks()]
    elif benchmark == "libero_10":
        resolved += [f"libero_10/{index}" for index in range(10)]
    elif benchmark is not None:
        raise ValueError(f"unknown benchmark {benchmark!r}; known: {', '.join(BENCHMARKS)}")
    if not resolved:
        raise ValueError("name a task (--task metaworld/reach-v3, --task libero_10/0) or a benchmark (--benchmark)")
    return resolved


def default_size(task: str) -> int:
    """The paper's resolution: 480² for Meta-World, 360² for LIBERO."""
    return 360 if is_libero(task) else 480
