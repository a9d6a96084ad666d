"""Frame -> policy inputs: which camera feeds which image feature, which state slice is the
policy's ``observation.state``. Pure numpy, no LeRobot import, so it is unit-tested on its own.

LeRobot names a policy's inputs ``observation.images.<name>`` (VISUAL, shape ``(3, H, W)``, float32
in [0, 1]) and ``observation.state`` (STATE, shape ``(D,)``); the language instruction goes in
``task``. The mapping here follows LeRobot's own simulator wrappers so a checkpoint trained there
(e.g. SmolVLA on LIBERO / Meta-World) sees the layout it was trained on:

- Meta-World: ``agent_pos = obs[:4]`` (hand xyz + gripper opening). The rest of the 39 floats
  (object and goal poses) is privileged and is never given to a policy.
- LIBERO: ``eef_pos (3) + axis_angle(eef_quat) (3) + gripper_qpos (2)`` = 8; the bridge sends
  ``eef_pos (3) + quat xyzw (4) + gripper (2)``, so the quaternion is turned into an axis-angle.
  Images: the bus carries robosuite's render turned upright (``raw[::-1]``, what the CRT is trained
  on); LeRobot's LIBERO pipeline (``LiberoProcessorStep``, the HuggingFaceVLA/libero convention)
  gives its policies the raw render turned 180° (``raw[::-1, ::-1]``), i.e. the bus frame mirrored
  left-right. :func:`policy_view` makes that turn, so a LeRobot LIBERO checkpoint sees its own
  convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Meta-World's 39-float observation: hand xyz (0:3), gripper opening (3), object poses (4:18), the
# previous frame's copy of those (18:36), the goal (36:39). Only 0..3 is proprioception.
METAWORLD_PROPRIO = np.array([0, 1, 2, 3])
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"


class FeatureMappingError(ValueError):
    """A frame that cannot feed the policy's declared inputs (missing camera, state too short)."""


def quat_to_axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a unit quaternion (x, y, z, w), as robosuite's ``quat2axisangle``."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    w = min(max(w, -1.0), 1.0)
    den = np.sqrt(max(1.0 - w * w, 0.0))
    if den < 1e-10:
        return np.zeros(3, dtype=np.float32)
    return (np.array([x, y, z]) * 2.0 * np.arccos(w) / den).astype(np.float32)


def proprio_state(task: str, state) -> np.ndarray:
    """The proprioceptive state a policy may see, in LeRobot's layout for the task's benchmark."""
    state = np.asarray(state, dtype=np.float32)
    benchmark = task.partition("/")[0]
    if benchmark == "metaworld":
        if state.shape[0] < 4:
            raise FeatureMappingError(f"Meta-World state has {state.shape[0]} floats; need at least 4")
        return state[METAWORLD_PROPRIO]
    if benchmark == "libero_10":
        # The bridge sends 9 floats (eef pos, quat, gripper qpos); with --privileged-state the
        # scene's vector follows them, which a policy must never see.
        if state.shape[0] < 9:
            raise FeatureMappingError(f"LIBERO state has {state.shape[0]} floats; the bridge sends at least 9")
        state = state[:9]
        return np.concatenate([state[:3], quat_to_axis_angle(state[3:7]), state[7:9]]).astype(np.float32)
    return state


def mirrored_for_policy(task: str) -> bool:
    """Whether the task's LeRobot policies see its bus frames mirrored in W (LIBERO)."""
    return task.partition("/")[0] == "libero_10"


def policy_view(task: str, pixels: np.ndarray) -> np.ndarray:
    """A bus frame as the task's LeRobot policies were trained to see it: LIBERO mirrored in W."""
    if mirrored_for_policy(task):
        return pixels[:, ::-1]
    return pixels


def image_chw(pixels: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """uint8 ``(H, W, 3)`` -> float32 ``(3, H, W)`` in [0, 1]; resized (bilinear) to ``shape``'s H, W
    when it differs."""
    if pixels.ndim != 3 or pixels.shape[2] != 3:
        raise FeatureMappingError(f"expected an (H, W, 3) RGB image, got {pixels.shape}")
    image = pixels.astype(np.float32).transpose(2, 0, 1) / 255.0
    if shape is not None and tuple(image.shape[1:]) != tuple(shape[-2:]):
        image = resize_bilinear(image, int(shape[-2]), int(shape[-1]))
    return image


def resize_bilinear(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """(C, H, W) float -> (C, height, width), half-pixel-centred bilinear (like torch's
    ``align_corners=False``)."""
    _, h, w = image.shape
    ys = np.clip((np.arange(height) + 0.5) * h / height - 0.5, 0, h - 1)
    xs = np.clip((np.arange(width) + 0.5) * w / width - 0.5, 0, w - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    wy, wx = (ys - y0)[None, :, None], (xs - x0)[None, None, :]
    top = image[:, y0][:, :, x0] * (1 - wx) + image[:, y0][:, :, x1] * wx
    bottom = image[:, y1][:, :, x0] * (1 - wx) + image[:, y1][:, :, x1] * wx
    return (top * (1 - wy) + bottom * wy).astype(np.float32)


@dataclass
class FeatureMap:
    """How a frame feeds a policy: image feature -> camera, and the state feature's width.

    ``image_features`` maps each VISUAL input key to its shape; ``camera_map`` names the camera for a
    feature (default: the feature's own suffix, ``observation.images.corner2`` <- ``corner2``; a
    policy with one image feature takes the frame's only camera whatever its name);
    ``instructions``, when the policy names the ones it knows, refuses a frame with another."""

    image_features: dict[str, tuple[int, ...]]
    state_dim: int | None = None
    camera_map: dict[str, str] | None = None
    instructions: tuple[str, ...] | None = None

    def camera_for(self, feature: str, cameras: list[str]) -> str:
        if self.camera_map and feature in self.camera_map:
            camera = self.camera_map[feature]
        else:
            camera = feature[len(IMAGE_PREFIX):] if feature.startswith(IMAGE_PREFIX) else feature
            if camera not in cameras and len(self.image_features) == 1 and len(cameras) == 1:
                camera = cameras[0]
        if camera not in cameras:
            raise FeatureMappingError(
                f"policy input {feature!r} wants camera {camera!r}; the frame has {cameras} "
                "(map it with --camera-map FEATURE=CAMERA)"
            )
        return camera

    def observation(self, task: str, images: dict[str, np.ndarray], state, instruction: str = "") -> dict:
        """The un-batched LeRobot observation dict (numpy) for one frame."""
        if self.instructions is not None and instruction not in self.instructions:
            raise FeatureMappingError(
                f"the policy knows the instructions {list(self.instructions)}; the {task} frame says {instruction!r}"
            )
        cameras = list(images)
        out: dict = {}
        for feature, shape in self.image_features.items():
            out[feature] = image_chw(policy_view(task, images[self.camera_for(feature, cameras)]), shape)
        if self.state_dim is not None:
            vector = proprio_state(task, state)
            if vector.shape[0] != self.state_dim:
                raise FeatureMappingError(
                    f"policy wants a {self.state_dim}-float {STATE_KEY}; the {task} frame gives {vector.shape[0]}"
                )
            out[STATE_KEY] = vector
        out["task"] = instruction
        return out


def parse_camera_map(items: list[str]) -> dict[str, str]:
    """``["observation.images.image=agentview", ...]`` -> dict; a bare name gets the image prefix."""
    mapping = {}
    for item in items:
        feature, sep, camera = item.partition("=")
        if not sep or not feature or not camera:
            raise FeatureMappingError(f"--camera-map wants FEATURE=CAMERA, got {item!r}")
        mapping[feature if feature.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + feature] = camera
    return mapping
