"""``crt_pixel``: a small pixel policy of ours behind LeRobot's policy interface.

No VLA weights can be loaded offline here, so the closed-loop evaluation needs a policy trained on
this machine that *has to look*: it sees one camera image and the proprioceptive state (hand xyz +
gripper, :mod:`crt_bridge.vla.features`), never the object or goal poses, and the tasks move their
object every episode. It plugs into LeRobot like any policy there:

- :class:`CrtPixelConfig` is a ``PreTrainedConfig`` registered as ``"crt_pixel"`` (``config.json``
  through draccus, as LeRobot saves every policy config);
- :class:`CrtPixelPolicy` is a ``PreTrainedPolicy`` (``select_action``, ``predict_action_chunk``,
  ``forward`` for the training loss, ``reset``), saved and loaded as ``model.safetensors``;
- :func:`make_crt_pixel_pre_post_processors` builds LeRobot ``PolicyProcessorPipeline``s
  (batch dim, device, mean/std normalisation of the state, un-normalisation of the action), saved
  next to the weights (``policy_preprocessor.json`` + a ``.safetensors`` of the statistics), so
  ``lerobot.policies.factory.make_pre_post_processors(cfg, pretrained_path=...)`` loads them back.

The network (≈0.2 M parameters, nanoGPT-sized to read): a 4-layer conv stem (stride 2, 2, 2, 1) ->
spatial soft-argmax keypoints (Levine et al. 2016: where each feature map peaks, as (x, y)), which
is what localising a button or a handle needs, concatenated with the normalised state -> MLP ->
``tanh`` action in [-1, 1] (the Meta-World action range). Training adds a random shift of up to 4
pixels (DrQ) so the keypoints cannot memorise pixel positions of the background.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.optim.optimizers import AdamWConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import (
    ACTION,
    OBS_STATE,
    POLICY_POSTPROCESSOR_DEFAULT_NAME,
    POLICY_PREPROCESSOR_DEFAULT_NAME,
)
from torch import Tensor, nn


@PreTrainedConfig.register_subclass("crt_pixel")
@dataclass
class CrtPixelConfig(PreTrainedConfig):
    channels: tuple[int, ...] = (16, 32, 64, 64)
    strides: tuple[int, ...] = (2, 2, 2, 1)
    hidden: int = 256
    shift_pixels: int = 4
    lr: float = 1e-3
    weight_decay: float = 1e-4
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,  # images stay in [0, 1]; the net centres them
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.IDENTITY,  # already in [-1, 1]; the head is a tanh
        }
    )

    def __post_init__(self):
        super().__post_init__()
        if len(self.channels) != len(self.strides):
            raise ValueError("channels and strides must have the same length")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return [0]

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.lr, weight_decay=self.weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if len(self.image_features) != 1:
            raise ValueError(f"crt_pixel takes exactly one image feature, got {list(self.image_features)}")
        if self.robot_state_feature is None or self.action_feature is None:
            raise ValueError("crt_pixel needs observation.state and action features")


def spatial_soft_argmax(features: Tensor) -> Tensor:
    """[B, C, H, W] -> [B, 2C]: the expected (x, y) in [-1, 1] of each channel's softmax."""
    b, c, h, w = features.shape
    weights = features.flatten(2).softmax(-1).view(b, c, h, w)
    ys = torch.linspace(-1.0, 1.0, h, device=features.device)
    xs = torch.linspace(-1.0, 1.0, w, device=features.device)
    x = (weights.sum(2) * xs).sum(-1)
    y = (weights.sum(3) * ys).sum(-1)
    return torch.cat([x, y], dim=1)


def random_shift(images: Tensor, pad: int) -> Tensor:
    """DrQ augmentation: replicate-pad by ``pad`` and crop back at a random offset per image."""
    if pad <= 0:
        return images
    b, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), device=images.device)
    dy = torch.randint(0, 2 * pad + 1, (b,), device=images.device)
    rows = (torch.arange(h, device=images.device)[None, :] + dy[:, None])  # [B, H]
    cols = (torch.arange(w, device=images.device)[None, :] + dx[:, None])  # [B, W]
    batch = torch.arange(b, device=images.device)[:, None, None]
    out = padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]
    return out.permute(0, 3, 1, 2).contiguous()


class PixelNet(nn.Module):
    def __init__(self, config: CrtPixelConfig, state_dim: int, action_dim: int):
        super().__init__()
        layers, c_in = [], 3
        for i, (c_out, stride) in enumerate(zip(config.channels, config.strides, strict=True)):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2), nn.GroupNorm(8, c_out), nn.GELU()]
            c_in = c_out
        self.stem = nn.Sequential(*layers[:-1])  # keypoints from the last conv's raw logits
        self.head = nn.Sequential(
            nn.Linear(2 * c_in + state_dim, config.hidden), nn.GELU(),
            nn.Linear(config.hidden, config.hidden), nn.GELU(),
            nn.Linear(config.hidden, action_dim),
        )

    def forward(self, image: Tensor, state: Tensor) -> Tensor:
        keypoints = spatial_soft_argmax(self.stem((image - 0.5) / 0.25))
        return torch.tanh(self.head(torch.cat([keypoints, state], dim=1)))


class CrtPixelPolicy(PreTrainedPolicy):
    config_class = CrtPixelConfig
    name = "crt_pixel"

    def __init__(self, config: CrtPixelConfig, **kwargs: Any):
        super().__init__(config)
        config.validate_features()
        self.image_key = next(iter(config.image_features))
        self.net = PixelNet(config, config.robot_state_feature.shape[0], config.action_feature.shape[0])

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Stateless (one observation, one action): nothing is carried across steps."""

    def _predict(self, batch: dict[str, Tensor]) -> Tensor:
        return self.net(batch[self.image_key], batch[OBS_STATE])

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self._predict(batch)[:, None]  # [B, 1, A]: a chunk of one

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        self.eval()
        return self._predict(batch)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        image = batch[self.image_key]
        if self.training:
            image = random_shift(image, self.config.shift_pixels)
        pred = self.net(image, batch[OBS_STATE])
        target = batch[ACTION]
        if target.ndim == 3:
            target = target[:, 0]
        loss = F.mse_loss(pred, target)
        return loss, {"l1": (pred - target).abs().mean().item()}


def make_crt_pixel_pre_post_processors(
    config: CrtPixelConfig, dataset_stats: dict[str, dict[str, Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    features = {**config.input_features, **config.output_features}
    pre = PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](
        steps=[
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=config.device),
            NormalizerProcessorStep(features=features, norm_map=config.normalization_mapping, stats=dataset_stats,
                                    device=config.device),
        ],
        name=POLICY_PREPROCESSOR_DEFAULT_NAME,
    )
    post = PolicyProcessorPipeline[PolicyAction, PolicyAction](
        steps=[
            UnnormalizerProcessorStep(features=config.output_features, norm_map=config.normalization_mapping,
                                      stats=dataset_stats),
            DeviceProcessorStep(device="cpu"),
        ],
        name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post


def default_config(camera: str, size: int, state_dim: int = 4, action_dim: int = 4, **kwargs) -> CrtPixelConfig:
    return CrtPixelConfig(
        device="cpu",
        input_features={
            f"observation.images.{camera}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
            OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        push_to_hub=False,
        **kwargs,
    )


def save_checkpoint(policy: CrtPixelPolicy, preprocessor, postprocessor, out) -> None:
    """LeRobot's checkpoint layout: config.json + model.safetensors + both processors (json +
    safetensors of the normaliser statistics)."""
    policy.save_pretrained(out)
    preprocessor.save_pretrained(out)
    postprocessor.save_pretrained(out)


def random_checkpoint(out, *, camera: str = "corner2", size: int = 120, seed: int = 0, state_dim: int = 4,
                      action_dim: int = 4) -> None:
    """A seeded, untrained checkpoint with unit statistics: for tests of the loading path and the bus
    (LIBERO's shape: ``camera="agentview", state_dim=8, action_dim=7``)."""
    torch.manual_seed(seed)
    config = default_config(camera, size, state_dim=state_dim, action_dim=action_dim)
    policy = CrtPixelPolicy(config)
    stats = {OBS_STATE: {"mean": torch.zeros(state_dim), "std": torch.ones(state_dim)},
             ACTION: {"mean": torch.zeros(action_dim), "std": torch.ones(action_dim)}}
    save_checkpoint(policy, *make_crt_pixel_pre_post_processors(config, stats), out)
