"""How restorations are scored: PSNR and SSIM on [0, 1] images, and the corruption mask.

One definition for training (validation each epoch), ``crt-eval-restore`` and the tests. SSIM is
pytorch-msssim's (11x11 Gaussian window, data range 1).
"""

from __future__ import annotations

import numpy as np
import torch
from pytorch_msssim import ssim

# A pixel counts as corrupted when any channel differs from the clean frame by more than half a
# u8 level (the frames are 8-bit, so "differs at all").
MASK_DIFFERENCE = 0.5 / 255


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-image PSNR in dB for images in [0,1] ([B] tensor)."""
    mse = (pred.float() - target.float()).pow(2).flatten(1).mean(1).clamp_min(1e-10)
    return 10.0 * torch.log10(1.0 / mse)


def ssim_per_image(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-image SSIM for images in [0,1] ([B] tensor)."""
    return ssim(pred.float(), target.float(), data_range=1.0, size_average=False)


def image_metrics(out: np.ndarray, clean: np.ndarray) -> tuple[float, float]:
    """(PSNR dB, SSIM) of one uint8 [H,W,3] image against its clean frame."""
    a = torch.from_numpy(np.array(out)).permute(2, 0, 1)[None].float() / 255
    b = torch.from_numpy(np.array(clean)).permute(2, 0, 1)[None].float() / 255
    return psnr(a, b).item(), ssim_per_image(a, b).item()


def corruption_mask(corrupted: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """[B,1,H,W] 1.0 where the corrupted frame differs from the clean one: the mask gate's target."""
    return ((corrupted - clean).abs().amax(1, keepdim=True) > MASK_DIFFERENCE).float()
