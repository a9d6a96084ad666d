"""``crt_pixel_mt``: the pixel policy for many tasks, conditioned on the instruction.

One checkpoint for every task it was trained on. The instruction (the ``task`` string LeRobot
passes with a batch, the frame's ``instruction`` on the bus) picks a learned task embedding from a
vocabulary saved in the config (``instructions``, sorted); an instruction outside it is an
:class:`UnknownInstruction` error, never a silent default. Everything else is ``crt_pixel``'s
(:mod:`crt_bridge.vla.pixel_policy`): the same LeRobot config / policy / processor plumbing, the
same proprioception, the same random-shift augmentation, the same spatial soft-argmax keypoints and
``tanh`` head. What differs:

- **Task conditioning, twice.** FiLM (Perez et al. 2018) after every conv block's GroupNorm:
  ``x * (1 + gamma(task)) + beta(task)``, initialised to the identity, so each task can pick which
  feature maps (and so which keypoints) matter: a drawer handle, a window handle, a puck. And the
  embedding again at the head, beside the keypoints and the state.
- **Capacity for ten tasks:** wider conv stem (32-64-96-128 channels, 128 keypoints) and head (512).
- **One camera or several** (LIBERO's agentview and wrist): one conv stem sees each camera's image
  (the same weights, as ACT's backbone does), and the head reads every camera's keypoints, in the
  order of the config's image features. With one camera it is the network the Meta-World
  checkpoints hold, weight for weight.

- **Action chunks, optionally** (``chunk_size``, ``n_action_steps``; Zhao et al. 2023, ACT): the
  head predicts the next ``chunk_size`` actions from one frame, trained on the expert's next
  ``chunk_size`` actions (the steps past the episode's end masked out), and ``select_action`` plays
  the first ``n_action_steps`` of a chunk before it looks again. A long episode then has fewer
  decisions to compound errors over. The default, 1 and 1, is one action per frame, the network
  every checkpoint before chunking holds (their ``config.json`` has neither key).
- **Temporal ensembling, optionally** (``temporal_ensemble_coeff``; ACT's inference scheme): a
  chunk is predicted at every step, and the action played is the weighted mean of every chunk's
  prediction for this step, the oldest weighted most (``exp(-coeff * i)`` for the i-th oldest):
  the policy still looks at every frame, and consecutive actions agree. It needs
  ``n_action_steps = 1``; it is an inference setting, so a trained chunked checkpoint can be run
  with it by its config alone.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from crt_bridge.vla.pixel_policy import (
    CrtPixelConfig,
    make_crt_pixel_pre_post_processors,
    random_shift,
    save_checkpoint,
    spatial_soft_argmax,
)


class UnknownInstruction(ValueError):
    """An instruction the policy was not trained on."""


def check_chunking(chunk_size: int, n_action_steps: int, temporal_ensemble_coeff: float | None = None) -> None:
    """A chunk plays at least one of its actions and at most all of them; an ensemble of chunks
    plays one step of each."""
    if not 1 <= n_action_steps <= chunk_size:
        raise ValueError(f"crt_pixel_mt needs 1 <= n_action_steps <= chunk_size; got n_action_steps "
                         f"{n_action_steps}, chunk_size {chunk_size}")
    if temporal_ensemble_coeff is not None and n_action_steps != 1:
        raise ValueError(f"crt_pixel_mt's temporal ensemble predicts a chunk every step: it needs n_action_steps 1, "
                         f"got {n_action_steps}")


class TemporalEnsemble:
    """The running weighted mean of every chunk's prediction for each coming step.

    For the step ``j`` ahead it holds the weighted sum of the predictions made for it so far and
    their weights; a new chunk adds its ``j``-th action to step ``j`` with the weight of its rank
    there (``exp(-coeff * n)``, ``n`` the predictions that step already has), and the current
    step's mean is played and dropped."""

    def __init__(self, coeff: float):
        self.coeff = coeff
        self.reset()

    def reset(self) -> None:
        self._sums: Tensor | None = None  # [B, K, A]
        self._weights: Tensor | None = None  # [K]
        self._counts: Tensor | None = None  # [K]

    def play(self, chunk: Tensor) -> Tensor:
        """``chunk`` ``[B, K, A]`` predicted now; returns the action ``[B, A]`` for this step."""
        if self._sums is None or self._sums.shape != chunk.shape:
            self._sums = torch.zeros_like(chunk)
            self._weights = chunk.new_zeros(chunk.shape[1])
            self._counts = chunk.new_zeros(chunk.shape[1])
        weight = torch.exp(-self.coeff * self._counts)
        self._sums += weight[None, :, None] * chunk
        self._weights += weight
        self._counts += 1
        action = self._sums[:, 0] / self._weights[0]
        # Step forward: the step after this one is now the current one; the chunk's horizon end is new.
        self._sums = torch.cat([self._sums[:, 1:], torch.zeros_like(self._sums[:, :1])], dim=1)
        self._weights = torch.cat([self._weights[1:], self._weights.new_zeros(1)])
        self._counts = torch.cat([self._counts[1:], self._counts.new_zeros(1)])
        return action


@PreTrainedConfig.register_subclass("crt_pixel_mt")
@dataclass
class CrtPixelMtConfig(CrtPixelConfig):
    channels: tuple[int, ...] = (32, 64, 96, 128)
    strides: tuple[int, ...] = (2, 2, 2, 1)
    hidden: int = 512
    task_dim: int = 32
    # The vocabulary: the instructions it was trained on, sorted; the embedding row is the index.
    instructions: tuple[str, ...] = ()
    # Actions predicted from one frame, and how many of them are played before the next prediction.
    chunk_size: int = 1
    n_action_steps: int = 1
    # With a chunk, predict it every step and play the weighted mean of the chunks' predictions.
    temporal_ensemble_coeff: float | None = None

    def __post_init__(self):
        super().__post_init__()
        self.instructions = tuple(self.instructions)
        if not self.instructions:
            raise ValueError("crt_pixel_mt needs the instructions it is trained on (config.instructions)")
        if len(set(self.instructions)) != len(self.instructions):
            raise ValueError(f"config.instructions has duplicates: {list(self.instructions)}")
        check_chunking(self.chunk_size, self.n_action_steps, self.temporal_ensemble_coeff)

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError("crt_pixel_mt needs at least one image feature")
        shapes = {feature.shape for feature in self.image_features.values()}
        if len(shapes) != 1:
            raise ValueError(f"crt_pixel_mt's cameras share one image size; got {sorted(shapes)}")
        if self.robot_state_feature is None or self.action_feature is None:
            raise ValueError("crt_pixel_mt needs observation.state and action features")


def make_crt_pixel_mt_pre_post_processors(config: CrtPixelMtConfig, dataset_stats=None):
    """``crt_pixel``'s pipelines (the ``task`` string passes through them untouched); named so
    LeRobot's plugin factory finds it for the type ``crt_pixel_mt``."""
    return make_crt_pixel_pre_post_processors(config, dataset_stats)


class PixelMtNet(nn.Module):
    def __init__(self, config: CrtPixelMtConfig, state_dim: int, action_dim: int, cameras: int = 1):
        super().__init__()
        self.embedding = nn.Embedding(len(config.instructions), config.task_dim)
        self.convs, self.norms, self.films = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        c_in = 3
        for i, (c_out, stride) in enumerate(zip(config.channels, config.strides, strict=True)):
            k = 5 if i == 0 else 3
            self.convs.append(nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2))
            self.norms.append(nn.GroupNorm(8, c_out))
            film = nn.Linear(config.task_dim, 2 * c_out)
            nn.init.zeros_(film.weight)
            nn.init.zeros_(film.bias)  # the identity at the start: gamma = beta = 0
            self.films.append(film)
            c_in = c_out
        self.head = nn.Sequential(
            nn.Linear(cameras * 2 * c_in + state_dim + config.task_dim, config.hidden), nn.GELU(),
            nn.Linear(config.hidden, config.hidden), nn.GELU(),
            nn.Linear(config.hidden, config.chunk_size * action_dim),
        )
        self.chunk_shape = (config.chunk_size, action_dim)

    def forward(self, images: list[Tensor], state: Tensor, task: Tensor) -> Tensor:
        """``images``: one ``[B, 3, H, W]`` per camera; they go through the stem as one batch.
        Returns the action chunk, ``[B, chunk_size, A]``."""
        embedding = self.embedding(task)
        cameras, batch = len(images), state.shape[0]
        x = (torch.cat(images) - 0.5) / 0.25
        stem_embedding = embedding.repeat(cameras, 1)
        last = len(self.convs) - 1
        for i, (conv, norm, film) in enumerate(zip(self.convs, self.norms, self.films, strict=True)):
            gamma, beta = film(stem_embedding)[:, :, None, None].chunk(2, dim=1)
            x = norm(conv(x)) * (1 + gamma) + beta
            if i != last:  # keypoints from the last block's raw (conditioned) logits
                x = F.gelu(x)
        # [cameras * B, 2C] -> [B, cameras * 2C]: each sample's cameras side by side.
        keypoints = spatial_soft_argmax(x).view(cameras, batch, -1).transpose(0, 1).reshape(batch, -1)
        out = torch.tanh(self.head(torch.cat([keypoints, state, embedding], dim=1)))
        return out.view(batch, *self.chunk_shape)


def chunk_errors(pred: Tensor, target: Tensor, is_pad: Tensor | None = None) -> Tensor:
    """Each sample's mean squared error over its chunk's real steps: ``pred`` ``[B, K, A]``, ``target``
    ``[B, K, A]`` (or ``[B, A]``, a chunk of one), ``is_pad`` ``[B, K]`` true past the episode's end."""
    if target.ndim == 2:
        target = target[:, None]
    target = target[:, : pred.shape[1]]
    if target.shape != pred.shape:
        raise ValueError(f"the target chunk {tuple(target.shape)} is shorter than the policy's {tuple(pred.shape)}")
    squared = (pred - target).pow(2).mean(-1)  # [B, K]
    if is_pad is None:
        return squared.mean(1)
    real = (~is_pad[:, : pred.shape[1]]).float()
    return (squared * real).sum(1) / real.sum(1).clamp_min(1.0)


class CrtPixelMtPolicy(PreTrainedPolicy):
    config_class = CrtPixelMtConfig
    name = "crt_pixel_mt"

    def __init__(self, config: CrtPixelMtConfig, **kwargs: Any):
        super().__init__(config)
        config.validate_features()
        self.image_keys = list(config.image_features)
        self._index = {instruction: i for i, instruction in enumerate(config.instructions)}
        self.net = PixelMtNet(config, config.robot_state_feature.shape[0], config.action_feature.shape[0],
                              cameras=len(self.image_keys))
        self._queue: deque[Tensor] = deque(maxlen=config.n_action_steps)
        self._ensemble = (TemporalEnsemble(config.temporal_ensemble_coeff)
                          if config.temporal_ensemble_coeff is not None else None)

    def task_indices(self, tasks: list[str] | str | None, batch_size: int) -> Tensor:
        """The embedding rows of a batch's instructions; :class:`UnknownInstruction` for one the
        policy was not trained on (or none given)."""
        if tasks is None:
            raise UnknownInstruction("crt_pixel_mt needs the task's instruction (the batch's 'task')")
        if isinstance(tasks, str):
            tasks = [tasks] * batch_size
        unknown = sorted({task for task in tasks if task not in self._index})
        if unknown:
            raise UnknownInstruction(f"crt_pixel_mt was not trained on the instruction(s) {unknown}; it knows "
                                     f"{list(self.config.instructions)}")
        return torch.tensor([self._index[task] for task in tasks], device=self.net.embedding.weight.device)

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Drops the actions left of the last chunk (a new episode looks afresh)."""
        self._queue.clear()
        if self._ensemble is not None:
            self._ensemble.reset()

    def _predict(self, batch: dict[str, Any], images: list[Tensor] | None = None) -> Tensor:
        images = [batch[key] for key in self.image_keys] if images is None else images
        return self.net(images, batch[OBS_STATE], self.task_indices(batch.get("task"), images[0].shape[0]))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        return self._predict(batch)  # [B, chunk_size, A]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """The next action: a new chunk's first, or the one after the last played, up to
        ``n_action_steps`` of each chunk; with a temporal ensemble, the chunks' mean for this step."""
        self.eval()
        if self._ensemble is not None:
            return self._ensemble.play(self._predict(batch))
        if not self._queue:
            chunk = self._predict(batch)[:, : self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))  # [B, A] per step
        return self._queue.popleft()

    def forward(self, batch: dict[str, Any]) -> tuple[Tensor, dict]:
        """MSE on the expert's actions (``action``: ``[B, A]``, or ``[B, K, A]`` with ``action_is_pad``
        for a chunk); the batch names each sample's task by its instruction (``task``, a list of
        strings, as LeRobot's loader gives it)."""
        images = [batch[key] for key in self.image_keys]
        if self.training:  # each camera shifted on its own
            images = [random_shift(image, self.config.shift_pixels) for image in images]
        pred = self._predict(batch, images)
        target = batch[ACTION]
        loss = chunk_errors(pred, target, batch.get("action_is_pad")).mean()
        first = target[:, 0] if target.ndim == 3 else target
        return loss, {"l1": (pred[:, 0] - first).abs().mean().item()}


def default_config(cameras: str | list[str], size: int, instructions: list[str], state_dim: int = 4,
                   action_dim: int = 4, **kwargs) -> CrtPixelMtConfig:
    """The config for ``cameras`` (one name or several, each a ``size``² image, in this order)."""
    cameras = [cameras] if isinstance(cameras, str) else list(cameras)
    return CrtPixelMtConfig(
        device="cpu",
        input_features={
            **{f"observation.images.{camera}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))
               for camera in cameras},
            OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        instructions=tuple(sorted(instructions)),
        push_to_hub=False,
        **kwargs,
    )


def random_checkpoint(out, instructions: list[str], *, camera: str | list[str] = "corner2", size: int = 120,
                      seed: int = 0, state_dim: int = 4, action_dim: int = 4, **kwargs) -> None:
    """A seeded, untrained checkpoint with unit statistics, for tests of the loading path and the bus
    (LIBERO's shape: ``camera=["agentview", "wrist"], state_dim=8, action_dim=7``)."""
    torch.manual_seed(seed)
    config = default_config(camera, size, instructions, state_dim=state_dim, action_dim=action_dim, **kwargs)
    policy = CrtPixelMtPolicy(config)
    stats = {OBS_STATE: {"mean": torch.zeros(state_dim), "std": torch.ones(state_dim)},
             ACTION: {"mean": torch.zeros(action_dim), "std": torch.ones(action_dim)}}
    save_checkpoint(policy, *make_crt_pixel_mt_pre_post_processors(config, stats), out)
