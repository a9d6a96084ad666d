"""Meta-World (v3) as a :class:`~crt_bridge.sim.Simulator`.

- Tasks: any of the 50 MT50 environment names (``reach-v3``, ...); :data:`MT50` lists them.
- Episode ``e`` of run seed ``s`` uses goal variation ``k`` of ``MT1(task, seed=s)``, with ``k``
  drawn from :func:`~crt_bridge.sim.episode_rng` ``(s, e)``: reproducible, and episodes differ
  (two episodes may draw the same ``k``). An evaluation protocol names each episode's scene
  instead, ``(seed, k)``: variation ``k`` of ``MT1(task, seed)``, so its scenes are distinct.
- Rendering: our own ``mujoco.Renderer`` per size with the CPU fast-render settings (no
  multisampling, no shadows, no reflections: ~10x faster than the default). The ``corner*``
  cameras come out rolled 180°; they are turned upright here. ``render_style`` (one of
  :data:`~crt_bridge.sim.render_styles.STYLES`, default ``fast``) renders other qualities and
  jitters lights and camera per episode, for the corruption detector's data.
- State: the full 39-float Meta-World observation (hand xyz, gripper, object poses, previous
  frame's copy, goal), because the scripted experts in ``metaworld.policies`` need it.
"""

from __future__ import annotations

import numpy as np

from crt_bridge.sim import Observation, episode_rng
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT
from crt_bridge.sim.gl import configure_gl
from crt_bridge.sim.render_styles import (
    DEFAULT_STYLE,
    STYLE_SALT,
    STYLES,
    RenderStyle,
    StyleJitter,
    downsample,
    style_named,
)

configure_gl()  # before anything imports mujoco

DEFAULT_CAMERA = "corner2"


def _all_envs() -> dict:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return ALL_V3_ENVIRONMENTS


def mt50_tasks() -> list[str]:
    """The 50 task names of MT50, in Meta-World's order."""
    return list(_all_envs().keys())


def instruction_for(task: str) -> str:
    """Meta-World has no language instructions; the task name in words stands in for one."""
    return task.removesuffix("-v3").replace("-", " ")


def needs_flip(camera: str) -> bool:
    return camera.startswith("corner")


class FastRenderer:
    """Renders named cameras of one MuJoCo model with the fast CPU settings, or with another
    style's quality and supersampling (:mod:`crt_bridge.sim.render_styles`)."""

    def __init__(self, model, data, width: int, height: int, style: RenderStyle = STYLES[DEFAULT_STYLE]):
        import mujoco

        self._mujoco = mujoco
        self._data = data
        self._fast = style.quality == "fast"
        self._supersample = style.supersample
        width, height = width * style.supersample, height * style.supersample
        # Read when the GL context is made: must be set before the Renderer exists.
        if self._fast:
            model.vis.quality.offsamples = 0
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
            model.vis.global_.offheight = max(height, model.vis.global_.offheight)
        self._renderer = mujoco.Renderer(model, height=height, width=width)

    def render(self, camera: str) -> np.ndarray:
        flags = self._renderer.scene.flags
        self._renderer.update_scene(self._data, camera=camera)
        if self._fast:
            flags[self._mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            flags[self._mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        image = downsample(self._renderer.render(), self._supersample)
        if needs_flip(camera):
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def close(self) -> None:
        self._renderer.close()


class MetaWorldSim:
    action_dim = 4

    def __init__(
        self,
        name: str,
        *,
        seed: int,
        width: int = 224,
        height: int = 224,
        cameras: list[str] | None = None,
        max_steps: int | None = None,
        render_style: str = DEFAULT_STYLE,
        camera_placement: str = DEFAULT_PLACEMENT,
    ):
        envs = _all_envs()
        if name not in envs:
            raise ValueError(f"unknown Meta-World task {name!r}; MT50 tasks are: {', '.join(envs)}")
        import metaworld

        self.name = name
        self.task = f"metaworld/{name}"
        self.instruction = instruction_for(name)
        self.seed = seed
        self._env = envs[name](render_mode=None, width=width, height=height)
        self._env.seed(seed)
        self._metaworld = metaworld
        self._tasks = metaworld.MT1(name, seed=seed).train_tasks
        self._tasks_of_seed = {seed: self._tasks}
        self.max_steps = max_steps or self._env.max_path_length
        available = [self._env.model.camera(i).name for i in range(self._env.model.ncam)]
        self.cameras = tuple(cameras or [DEFAULT_CAMERA])
        unknown = [camera for camera in self.cameras if camera not in available]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown} for {name}; available: {', '.join(available)}")
        if camera_placement not in CAMERA_PLACEMENTS:
            raise ValueError(f"unknown camera placement {camera_placement!r}; known: {', '.join(CAMERA_PLACEMENTS)}")
        self.camera_placement = camera_placement
        for camera, position in CAMERA_PLACEMENTS[camera_placement].items():
            self._env.model.cam_pos[self._env.model.camera(camera).id] = position  # before the jitter's snapshot
        self.render_style = style_named(render_style)
        self._renderer = FastRenderer(self._env.model, self._env.data, width, height, self.render_style)
        self._jitter = StyleJitter(self._env.model, self.render_style, list(self.cameras))
        self.variation: int | None = None
        self.style_draw: dict = {}

    def reset(self, episode: int, scene: tuple[int, int] | None = None) -> Observation:
        if scene is None:
            tasks = self._tasks
            self.variation = int(episode_rng(self.seed, episode).integers(len(tasks)))
        else:
            scene_seed, self.variation = scene
            if scene_seed not in self._tasks_of_seed:
                self._tasks_of_seed[scene_seed] = self._metaworld.MT1(self.name, seed=scene_seed).train_tasks
            tasks = self._tasks_of_seed[scene_seed]
            if not 0 <= self.variation < len(tasks):
                raise ValueError(f"{self.name}: variation {self.variation} of seed {scene_seed} does not exist "
                                 f"(0-{len(tasks) - 1})")
        self._env.set_task(tasks[self.variation])
        state, _ = self._env.reset()
        self.style_draw = self._jitter.apply(np.random.default_rng([self.seed, episode, STYLE_SALT]))
        # The placement this variation put the object (and goal) at: what makes a scene a scene.
        placement = [float(v) for v in self._env._last_rand_vec]
        return Observation(images=self._render(), state=state, info={"variation": self.variation, "scene": placement})

    def goals_met(self) -> None:
        return None  # one success test per task, nothing in between

    def step(self, action: np.ndarray, render: bool = True) -> Observation:
        """One control step; ``render=False`` skips the cameras (images is then empty), for data
        collectors that keep only some steps' frames."""
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (self.action_dim,):
            raise ValueError(f"Meta-World takes a {self.action_dim}-float action, got shape {action.shape}")
        state, reward, _, truncated, info = self._env.step(np.clip(action, -1.0, 1.0))
        return Observation(
            images=self._render() if render else {},
            state=state,
            reward=float(reward),
            success=bool(info.get("success", 0.0)),
            truncated=bool(truncated) or self._env.curr_path_length >= self.max_steps,
            info=info,
        )

    def render(self) -> dict[str, np.ndarray]:
        return self._render()

    def _render(self) -> dict[str, np.ndarray]:
        return {camera: self._renderer.render(camera) for camera in self.cameras}

    def close(self) -> None:
        self._renderer.close()
        self._env.close()
