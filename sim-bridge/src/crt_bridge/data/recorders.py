"""Recording clean sets from the simulators.

Meta-World: the scripted expert of ``metaworld.policies`` drives each episode; only successful
episodes are kept (failed ones are tried again with the next episode id, up to ``max_attempts``).
LIBERO-10, two sources. The task demonstrations (:func:`record_libero_expert`): the scripted
expert (:mod:`crt_bridge.sim.libero_expert`) does the task from the suite's init states of the set's
purpose (training 0-29, dev 30-34, test 35-49), so the frames are the ones a policy sees in the
closed loop; successful episodes only. And the first sets' arm sweeps (:func:`record_libero`):
init states and a seeded scripted motion (piecewise-constant end-effector velocities pulled back
towards the start pose, with gripper opening and closing) through the workspace: clean views of
the real scenes, not task demonstrations.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from crt_bridge.data.clean_set import CleanSetWriter, Episode, set_meta
from crt_bridge.sim import episode_rng
from crt_bridge.sim.seeds import DEV_SEEDS, TEST_SEEDS, libero_scene, refuse_test_seed

log = logging.getLogger("crt-dataset")


def expert_episode(sim, expert, episode: int, max_steps: int, every: int = 1) -> Episode:
    """One Meta-World episode under the scripted expert, every observation's state kept and the
    images of every ``every``-th step (the others are not rendered: ``{}``)."""
    obs = sim.reset(episode)
    images, states = [obs.images], [list(obs.state)]
    success = False
    for step in range(1, max_steps + 1):
        obs = sim.step(expert.action(sim.task, obs.state), render=step % every == 0)
        images.append(obs.images)
        states.append(list(obs.state))
        if obs.success:
            success = True
            break
        if obs.truncated:
            break
    info = {"variation": sim.variation} | ({"render_style": sim.style_draw} if sim.style_draw else {})
    return Episode(sim.task, sim.instruction, episode, images, success, info, states)


PURPOSES = ("train", "dev", "test")


def check_purpose(purpose: str, seed: int, who: str) -> dict:
    """A clean set is for training (any seed but the test ones), or is held out: a dev set (dev
    seeds only, for choosing between trained models) or a test set (test seeds only, for the once-only
    final score). Held-out sets are marked so that crt-train refuses them; returns what its
    meta.json records."""
    if purpose not in PURPOSES:
        raise ValueError(f"{who}: purpose {purpose!r} is not one of {', '.join(PURPOSES)}")
    if purpose == "train":
        refuse_test_seed(seed, who)
        return {"purpose": purpose}
    seeds = DEV_SEEDS if purpose == "dev" else TEST_SEEDS
    if seed not in seeds:
        raise ValueError(f"{who}: a {purpose} set is drawn from the {purpose} seeds ({seeds.start}-{seeds.stop - 1}), "
                         f"not {seed}")
    return {"purpose": purpose}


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
    render_style: str = "fast",
    keep_failed: bool = False,
    purpose: str = "train",
    camera_placement: str = "metaworld",
) -> CleanSetWriter:
    """``keep_failed``: keep episodes the expert failed too (their frames are as clean; the
    detector's data wants every scene, and some MT50 experts rarely succeed). ``purpose``: see
    :func:`check_purpose`."""
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim

    marked = check_purpose(purpose, seed, "crt-dataset metaworld")
    expert = MetaWorldExpert()
    source = "metaworld.policies scripted expert, " + ("every episode" if keep_failed else "successful episodes only")
    meta = set_meta("metaworld", source, tasks, width, height, cameras or ["corner2"], seed, every)
    writer = CleanSetWriter(out, meta | marked | {"render_style": render_style, "camera_placement": camera_placement})
    episode_id = 0
    try:
        for task in tasks:
            sim = MetaWorldSim(task.removeprefix("metaworld/"), seed=seed, width=width, height=height, cameras=cameras,
                               render_style=render_style, camera_placement=camera_placement)
            try:
                kept = 0
                attempts = 0
                while kept < episodes:
                    if attempts >= episodes * max_attempts:
                        raise RuntimeError(
                            f"{task}: the expert succeeded in only {kept} of {attempts} episodes; "
                            f"raise --max-steps or --max-attempts"
                        )
                    episode = expert_episode(sim, expert, episode_id, max_steps or sim.max_steps, every)
                    attempts += 1
                    episode_id += 1
                    if episode.success or keep_failed:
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
    render_style: str | None = None,
    first_episode: int = 0,
    suite: str = "libero_10",
) -> CleanSetWriter:
    """``first_episode``: the first episode id (and so init state, ``episode mod 50``); ``suite``:
    the LIBERO suite the indices are of."""
    from crt_bridge.sim.libero import CAMERAS, LiberoSim

    refuse_test_seed(seed, "crt-dataset libero")
    meta = set_meta(suite, "suite init states + seeded scripted workspace sweep (not task demonstrations)",
                    [f"{suite}/{index}" for index in indices], width, height, cameras or list(CAMERAS), seed, every)
    writer = CleanSetWriter(out, meta | {"steps": steps} | ({"render_style": render_style} if render_style else {}))
    episode_id = first_episode
    try:
        for index in indices:
            sim = LiberoSim(str(index), seed=seed, width=width, height=height, cameras=cameras,
                            render_style=render_style, suite=suite)
            try:
                for _ in range(episodes):
                    obs = sim.reset(episode_id)
                    motion = WorkspaceSweep(seed, episode_id)
                    images, states = [obs.images], [list(obs.state)]
                    for _ in range(steps):
                        obs = sim.step(motion.action(obs.state))
                        images.append(obs.images)
                        states.append(list(obs.state))
                    info = {"init_state": sim.init_state_index} | (
                        {"render_style": sim.style_draw} if sim.style_draw else {})
                    writer.keep(Episode(sim.task, sim.instruction, episode_id, images, obs.success, info, states),
                                seed, every)
                    episode_id += 1
            finally:
                sim.close()
    finally:
        writer.close()
    return writer


def record_libero_expert(
    out: Path,
    indices: list[int],
    *,
    episodes: int,
    seed: int,
    width: int,
    height: int,
    cameras: list[str] | None,
    every: int = 1,
    purpose: str = "train",
    max_steps: int | None = None,
    max_attempts: int = 2,
    render_quality: str = "fast",
) -> CleanSetWriter:
    """LIBERO-10 task demonstrations: ``episodes`` successful expert episodes per task, each from
    its own scene of the purpose's init states (:func:`crt_bridge.sim.seeds.libero_scene`), every ``every``-th
    frame kept as the bus carries it (robosuite's render turned upright). ``render_quality``: the
    closed loop's (``fast``, what the LIBERO protocols and collections run)."""
    from crt_bridge.sim.expert import LiberoExperts
    from crt_bridge.sim.libero import CAMERAS, LiberoSim

    marked = check_purpose(purpose, seed, "crt-dataset libero --expert")
    experts = LiberoExperts()
    tasks = [f"libero_10/{index}" for index in indices]
    source = f"scripted LIBERO-10 expert from the {purpose} init states, successful episodes only"
    meta = set_meta("libero_10", source, tasks, width, height, cameras or list(CAMERAS), seed, every)
    writer = CleanSetWriter(out, meta | marked | {"render_quality": render_quality})
    episode_id = 0  # run-wide, so no two frames of the set share (episode, step, camera)
    try:
        for index, task in zip(indices, tasks, strict=True):
            sim = LiberoSim(str(index), seed=seed, width=width, height=height, cameras=cameras,
                            render_quality=render_quality, privileged_state=True)
            try:
                kept = attempts = 0
                while kept < episodes:
                    if attempts >= episodes * max_attempts:
                        raise RuntimeError(f"{task}: the expert succeeded in only {kept} of {attempts} episodes")
                    scene = libero_scene(purpose, seed, attempts)
                    episode = _libero_expert_episode(sim, experts, episode_id, scene, max_steps or sim.max_steps)
                    attempts += 1
                    episode_id += 1
                    if episode.success:
                        writer.keep(episode, seed, every)
                        kept += 1
                    else:
                        log.info("%s init state %d: expert failed, dropped", task, episode.info["init_state"])
            finally:
                sim.close()
            log.info("%s: kept %d episodes of %d", task, kept, attempts)
    finally:
        writer.close()
    return writer


def _libero_expert_episode(sim, experts, episode: int, scene: tuple[int, int], max_steps: int) -> Episode:
    obs = sim.reset(episode, scene)
    images, states = [obs.images], [list(obs.state)]
    for step in range(max_steps):
        obs = sim.step(np.clip(experts.action(sim.task, obs.state, episode, step), -1.0, 1.0))
        images.append(obs.images)
        states.append(list(obs.state))
        if obs.success or obs.truncated:
            break
    info = {"init_state": sim.init_state_index, "scene": list(scene)}
    return Episode(sim.task, sim.instruction, episode, images, bool(obs.success), info, states)
