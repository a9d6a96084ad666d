"""The run's configuration: the training presets (paper Table II and the CPU ones) and the
rule that picks `best.safetensors`."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    lr: float = 1e-4
    batch_size: int = 12
    accumulation: int = 12
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.5, 0.999)
    lr_d: float | None = None  # discriminator lr (default: lr)
    crop: int | None = None  # None: whole frames
    lambda_l1: float = 10.0
    lambda_ssim: float = 1.0
    lambda_adv: float = 0.05
    lambda_mask: float = 1.0  # the mask gate's BCE (only with a mask-gated generator)
    lambda_policy: float = 0.0  # the policy loss (ours; crt_models.policy_loss), off by default
    warmup_steps: int = 0
    val_limit: int | None = None  # validation pairs per epoch (None: all)
    val_crop: int | None = None  # center crop for validation (None: whole frames)


TRAIN_PRESETS: dict[str, TrainConfig] = {
    "tiny": TrainConfig(epochs=1, lr=2e-3, batch_size=4, accumulation=1, crop=32, val_limit=8),
    "cpu-small": TrainConfig(epochs=1000, lr=6e-4, batch_size=8, accumulation=1, crop=96, warmup_steps=100,
                             val_limit=60),
    # The convolutional family trains on the same schedule as the ViT it is compared with.
    "conv-tiny": TrainConfig(epochs=1, lr=2e-3, batch_size=4, accumulation=1, crop=32, val_limit=8),
    "conv-small": TrainConfig(epochs=1000, lr=6e-4, batch_size=8, accumulation=1, crop=96, warmup_steps=100,
                              val_limit=60),
    "conv-fine": TrainConfig(epochs=1000, lr=6e-4, batch_size=8, accumulation=1, crop=64, warmup_steps=100,
                             val_limit=60),
    # Paper Table II.
    "libero": TrainConfig(epochs=30, lr=1e-4, batch_size=12, accumulation=12),
    "metaworld": TrainConfig(epochs=37, lr=7e-4, batch_size=8, accumulation=32),
}


IDENTITY = "none"  # the label of --identity-pairs' clean -> clean pairs


class TrainError(ValueError):
    """The run cannot start or go on as configured; the message says what to change."""


SELECTION_RULES = ("mean", "worst-gain", "action-fidelity")


def selection_score(metrics: dict, rule: str) -> float:
    """What `best.safetensors` maximises: the mean validation PSNR; the smallest gain over the
    corrupted input among the corruption types (a model that hurts one corruption scores low); or
    minus the worst corruption's action fidelity (``metrics["action_fidelity"]``: {corruption:
    mean |Δa| / mean |a|}, the policy's action moved least where it is moved most)."""
    if rule == "mean":
        return metrics["mean"]["psnr"]
    if rule == "action-fidelity":
        return -max(v for k, v in metrics["action_fidelity"].items() if k != "clean" and v is not None)
    return min(v["psnr"] - v["psnr_in"] for k, v in metrics.items() if k not in ("mean", "action_fidelity"))
