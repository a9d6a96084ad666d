"""Loading a LeRobot policy with its own processors, and acting with it on one wire frame.

Loading (:func:`load_policy`): a local directory saved by LeRobot (``config.json``,
``model.safetensors``, ``policy_preprocessor.json``, ``policy_postprocessor.json``) or a hub id
(SmolVLA ``lerobot/smolvla_base``, pi0.5 ``lerobot/pi05_base`` or their fine-tunes), which
``huggingface_hub`` resolves from its cache when ``HF_HUB_OFFLINE=1`` (set by default here) and
downloads otherwise. The policy classes come from LeRobot's own factory
(``get_policy_class(config.type)``); ``crt_pixel`` and ``crt_pixel_mt`` (ours) register themselves
on import. A policy whose config names the instructions it knows (``crt_pixel_mt``'s
``instructions``) refuses a frame with another one (:class:`~crt_bridge.vla.features.FeatureMap`).
SmolVLA and pi0.5 need ``transformers`` (the ``vla`` extra has it) and their weights, which this offline machine
does not have; pi0.5's real weights also need LeRobot's fork of transformers (not on PyPI).
``crt-vla-tiny smolvla|pi05 DIR`` (:mod:`crt_bridge.vla.tiny_vla`) writes small random-weight
directories of both that load here through the same path.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crt_bridge.bus.frames import frame_images
from crt_bridge.vla.features import STATE_KEY, FeatureMap

CHECKPOINT_FILES = ("config.json", "model.safetensors")
# LeRobot's policies that run only on its openpi fork of transformers (they check for it).
OPENPI_TYPES = ("pi0", "pi05", "pi0_fast")


class PolicyLoadError(RuntimeError):
    """The checkpoint cannot be loaded; the message says what to do."""


def resolve_checkpoint(path_or_id: str) -> str:
    """A local checkpoint directory, or a hub id resolved (from the cache when offline) to one."""
    path = Path(path_or_id).expanduser()
    looks_local = path.exists() or path_or_id.startswith((".", "/", "~")) or path_or_id.count("/") != 1
    if looks_local:
        if not path.is_dir():
            raise PolicyLoadError(f"no checkpoint directory at {path_or_id!r} (a LeRobot policy folder or a hub id "
                                  "such as lerobot/smolvla_base)")
        missing = [name for name in CHECKPOINT_FILES if not (path / name).is_file()]
        if missing:
            raise PolicyLoadError(f"{path} is not a LeRobot checkpoint: {', '.join(missing)} missing "
                                  "(save it with policy.save_pretrained and its processors' save_pretrained)")
        return str(path)
    try:
        from huggingface_hub import snapshot_download
    except ImportError as err:  # pragma: no cover - comes with lerobot
        raise PolicyLoadError("huggingface_hub is not installed: pip install 'crt-bridge[vla]'") from err
    offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False")
    try:
        return snapshot_download(path_or_id, local_files_only=offline)
    except Exception as err:  # noqa: BLE001 - huggingface_hub raises several kinds
        hint = ("HF_HUB_OFFLINE=1 and it is not in the local hub cache: download it where there is a hub "
                f"(huggingface-cli download {path_or_id}) or pass a local directory") if offline else str(err)
        raise PolicyLoadError(f"cannot resolve hub id {path_or_id!r}: {hint}") from err


@dataclass
class LoadedPolicy:
    policy: object
    preprocessor: object
    postprocessor: object
    feature_map: FeatureMap
    type: str
    path: str


def load_policy(path_or_id: str, *, device: str = "cpu", camera_map: dict[str, str] | None = None) -> LoadedPolicy:
    """Loads a LeRobot policy and its own processors from a checkpoint directory or hub id."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    path = resolve_checkpoint(path_or_id)
    try:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.configs.types import FeatureType
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        from crt_bridge.vla.pixel_mt_policy import CrtPixelMtPolicy  # registers "crt_pixel_mt"
        from crt_bridge.vla.pixel_policy import CrtPixelPolicy  # registers "crt_pixel"
    except ImportError as err:
        raise PolicyLoadError(f"LeRobot is not installed ({err}): run scripts/setup.sh (it installs sim-bridge[vla])") \
            from err
    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    ours = {"crt_pixel": CrtPixelPolicy, "crt_pixel_mt": CrtPixelMtPolicy}
    if config.type in ours:
        policy_class = ours[config.type]
    else:
        try:
            policy_class = get_policy_class(config.type)
        except (ImportError, ValueError) as err:
            raise PolicyLoadError(f"policy type {config.type!r} cannot be built here: {err}") from err
    with _built_at_its_sizes(config, path):
        policy = policy_class.from_pretrained(path, config=config)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    images = {key: tuple(ft.shape) for key, ft in config.input_features.items() if ft.type is FeatureType.VISUAL}
    state = config.input_features.get(STATE_KEY)
    instructions = tuple(getattr(config, "instructions", ()) or ()) or None
    feature_map = FeatureMap(images, state.shape[0] if state is not None else None, camera_map, instructions)
    return LoadedPolicy(policy, preprocessor, postprocessor, feature_map, config.type, path)


def _built_at_its_sizes(config, path: str):
    """How the policy is built: a pi0.5 directory with a ``pi05_sizes.json`` (``crt-vla-tiny pi05``)
    at its sizes (:mod:`crt_bridge.vla.pi05_sizes`); the openpi family refused before anything is
    built where LeRobot's fork of transformers is missing; everything else as LeRobot builds it."""
    from contextlib import nullcontext

    from crt_bridge.vla.pi05_sizes import Pi05Sizes, fork_installed, has_sizes, pi05_sizes

    if config.type == "pi05" and has_sizes(path):
        return pi05_sizes(Pi05Sizes.read(Path(path)), config.paligemma_variant, config.action_expert_variant)
    # LeRobot checks for its fork only after building the whole model (pi0.5: 13 GiB in float32).
    if config.type in OPENPI_TYPES and not fork_installed():
        raise PolicyLoadError(f"{config.type} needs LeRobot's fork of transformers (branch fix/lerobot_openpi, "
                              "not on PyPI); this environment has stock transformers. A directory made by "
                              "crt-vla-tiny pi05 runs without it.")
    return nullcontext()


@dataclass
class Actor:
    """One frame in, one action vector out, through the policy's own processors."""

    loaded: LoadedPolicy
    episode_key: tuple | None = None
    resets: int = 0

    def reset(self) -> None:
        """Forget everything the policy and its processors hold from earlier frames."""
        self.loaded.policy.reset()
        for pipeline in (self.loaded.preprocessor, self.loaded.postprocessor):
            pipeline.reset()
        self.resets += 1

    def act(self, frame) -> np.ndarray:
        """The action for a wire frame; the policy is reset at each episode's first frame."""
        key = (frame.task, frame.episode)
        if frame.step == 0 or key != self.episode_key:
            self.reset()
            self.episode_key = key
        return self.action(frame.task, frame.instruction, frame_images(frame), list(frame.state))

    def first_action(self, task: str, instruction: str, images: dict[str, np.ndarray], state) -> np.ndarray:
        """The action a freshly reset policy takes on one frame: an open-loop probe that no
        earlier frame (an action queue, a temporal ensemble) can colour."""
        self.reset()
        self.episode_key = None
        return self.action(task, instruction, images, state)

    def action(self, task: str, instruction: str, images: dict[str, np.ndarray], state) -> np.ndarray:
        """One observation through the policy's pre-processor, ``select_action``, post-processor."""
        import torch

        observation = self.loaded.feature_map.observation(task, images, list(state), instruction)
        observation = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in observation.items()}
        with torch.inference_mode():
            batch = self.loaded.preprocessor(observation)
            action = self.loaded.policy.select_action(batch)
            action = self.loaded.postprocessor(action)
        return np.asarray(action, dtype=np.float32).reshape(-1)
