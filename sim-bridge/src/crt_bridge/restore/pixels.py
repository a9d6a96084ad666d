"""Pixel conversions and the bilinear resize, exactly as crt-node does them.

The wire carries RGB8; the model takes float32 CHW in [0, 1]. crt-node divides by 255 in float32,
rounds the model's output half away from zero (Rust's ``f32::round``, not numpy's half-to-even),
clamps to [0, 255] and maps NaN to 0; its resize is pixel-centre aligned bilinear in float32,
rounded the same way (``services/crt-node/src/pixels.rs``). Doing the same arithmetic in the same
precision here is what lets the in-process step and the bus path give the same pixels.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32


def round_half_away(values: np.ndarray) -> np.ndarray:
    """Rust's ``f32::round``: halves go away from zero (``np.round`` sends them to even)."""
    whole = np.trunc(values)
    return whole + np.where(np.abs(values - whole) >= F32(0.5), np.sign(values), F32(0)).astype(values.dtype)


def rgb8_to_chw(image: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) -> float32 (3, H, W) in [0, 1]."""
    return image.transpose(2, 0, 1).astype(F32) / F32(255.0)


def chw_to_rgb8(image: np.ndarray) -> np.ndarray:
    """float32 (3, H, W) -> uint8 (H, W, 3): times 255, rounded half away, clamped, NaN to 0."""
    scaled = round_half_away(image.astype(F32) * F32(255.0))
    scaled = np.nan_to_num(scaled, nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(scaled, 0, 255).astype(np.uint8).transpose(1, 2, 0)


def _axis(count: int, scale: np.float32, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each destination index: the two source indices around it and the second one's weight."""
    position = np.maximum((np.arange(count, dtype=F32) + F32(0.5)) * scale - F32(0.5), F32(0.0))
    lower = np.minimum(np.floor(position).astype(np.int64), length - 1)
    upper = np.minimum(lower + 1, length - 1)
    return lower, upper, position - lower.astype(F32)


def resize_rgb8(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of uint8 (H, W, 3) to (height, width, 3), pixel-centre aligned."""
    src_h, src_w = image.shape[:2]
    if (src_h, src_w) == (height, width):
        return image.copy()
    y0, y1, fy = _axis(height, F32(src_h) / F32(height), src_h)
    x0, x1, fx = _axis(width, F32(src_w) / F32(width), src_w)
    src = image.astype(F32)
    fx = fx[None, :, None]
    top = src[y0][:, x0] * (F32(1.0) - fx) + src[y0][:, x1] * fx
    bottom = src[y1][:, x0] * (F32(1.0) - fx) + src[y1][:, x1] * fx
    fy = fy[:, None, None]
    return round_half_away(top * (F32(1.0) - fy) + bottom * fy).astype(np.uint8)
