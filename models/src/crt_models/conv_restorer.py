"""A convolutional restorer: the efficient alternative to the paper's ViT (ours, not the paper's).

NAFNet's design (Chen et al., "Simple Baselines for Image Restoration", ECCV 2022), small: a
U-Net of NAF blocks. A NAF block is

    x + beta  * conv1x1(SCA(SimpleGate(dwconv3x3(conv1x1(LayerNorm2d(x))))))      (spatial mixing)
    y + gamma * conv1x1(SimpleGate(conv1x1(LayerNorm2d(y))))                        (channel FFN)

with SimpleGate(z) = z[:C] * z[C:] (a gate in place of an activation) and SCA a channel attention
from the global mean. A space-to-depth stem (PixelUnshuffle) brings the frame to 1/`stem` of its
side; the U-Net then halves the resolution and doubles the width per level (2x2 stride-2 convs
down, 1x1 conv + PixelShuffle up, skips added); a 3x3 conv and a PixelShuffle map the top level
back to every pixel's correction (and, with `mask_gate`, a mask logit), added to the input like
the ViT's.

Why it is here: on 2 CPU cores a ViT at 120² spends its budget on global attention over a few
hundred tokens, where the corruptions (lines, drops, a square, noise) are local. A conv net's cost
is linear in the pixels, its receptive field grows per level, and it exports to plain ONNX ops
(Conv, Mul, ReduceMean, DepthToSpace). Same interface as `CRTGenerator`: `forward(image,
return_mask_logits)`, residual start at the identity, optional mask gate, any H, W that are
multiples of `cfg.multiple` (stem × 2 ** levels).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .layers import restore_from_head

FAMILY = "nafnet"


@dataclass(frozen=True)
class ConvConfig:
    # Space-to-depth factor of the stem (PixelUnshuffle in, PixelShuffle out): the U-Net works at
    # 1/stem of the frame, which on a CPU is most of the speed (full-resolution depthwise convs
    # and per-pixel norms are slow), while the head still predicts every pixel.
    stem: int = 2
    width: int = 24
    # NAF blocks per encoder level (one level per entry), in the middle, per decoder level.
    enc_blocks: tuple[int, ...] = (1, 1, 2)
    middle_blocks: int = 2
    dec_blocks: tuple[int, ...] = (1, 1, 1)
    residual: bool = True
    mask_gate: bool = False
    image_size: int = 128
    family: str = FAMILY

    def __post_init__(self):
        # JSON (checkpoint metadata) gives lists back; keep the config hashable and comparable.
        object.__setattr__(self, "enc_blocks", tuple(self.enc_blocks))
        object.__setattr__(self, "dec_blocks", tuple(self.dec_blocks))
        if len(self.enc_blocks) != len(self.dec_blocks):
            raise ValueError(f"as many decoder levels as encoder levels: {self.enc_blocks} vs {self.dec_blocks}")
        if self.family != FAMILY:
            raise ValueError(f"ConvConfig is the {FAMILY!r} family, not {self.family!r}")

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this: the stem divides them, then every level halves them."""
        return self.stem * 2 ** len(self.enc_blocks)

    def to_dict(self) -> dict:
        return asdict(self)


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of every pixel of an NCHW tensor: the fused kernel (one
    LayerNormalization node in ONNX) on a channels-last view, faster on a CPU than the per-op
    mean and variance."""

    def __init__(self, channels: int, eps: float = 1e-6):
        super().__init__(channels, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


def simple_gate(x: torch.Tensor) -> torch.Tensor:
    a, b = x.chunk(2, dim=1)
    return a * b


class NAFBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        wide = 2 * channels
        self.norm1 = LayerNorm2d(channels)
        self.expand = nn.Conv2d(channels, wide, 1)
        self.depthwise = nn.Conv2d(wide, wide, 3, padding=1, groups=wide)
        self.attention = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(channels, channels, 1))
        self.project = nn.Conv2d(channels, channels, 1)
        self.norm2 = LayerNorm2d(channels)
        self.ffn_in = nn.Conv2d(channels, wide, 1)
        self.ffn_out = nn.Conv2d(channels, channels, 1)
        # NAFNet's learnable residual scales, starting at zero: every block starts as the identity.
        self.beta = nn.Parameter(torch.zeros(1, channels, 1, 1))
        self.gamma = nn.Parameter(torch.zeros(1, channels, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = simple_gate(self.depthwise(self.expand(self.norm1(x))))
        y = self.project(y * self.attention(y))
        x = x + self.beta * y
        y = self.ffn_out(simple_gate(self.ffn_in(self.norm2(x))))
        return x + self.gamma * y


def _stage(channels: int, blocks: int) -> nn.Sequential:
    return nn.Sequential(*(NAFBlock(channels) for _ in range(blocks)))


class ConvRestorer(nn.Module):
    # Windowed inference is a ViT export option; a conv net's cost is already linear in the pixels.
    window: int | None = None

    def __init__(self, cfg: ConvConfig):
        super().__init__()
        if cfg.mask_gate and not cfg.residual:
            raise ValueError("mask_gate gates the residual correction: it needs residual=True")
        self.cfg = cfg
        self.multiple = cfg.multiple
        width = cfg.width
        self.intro = nn.Sequential(nn.PixelUnshuffle(cfg.stem), nn.Conv2d(3 * cfg.stem**2, width, 3, padding=1))
        self.encoders, self.downs = nn.ModuleList(), nn.ModuleList()
        for blocks in cfg.enc_blocks:
            self.encoders.append(_stage(width, blocks))
            self.downs.append(nn.Conv2d(width, 2 * width, 2, stride=2))
            width *= 2
        self.middle = _stage(width, cfg.middle_blocks)
        self.ups, self.decoders = nn.ModuleList(), nn.ModuleList()
        for blocks in cfg.dec_blocks:
            self.ups.append(nn.Sequential(nn.Conv2d(width, 2 * width, 1, bias=False), nn.PixelShuffle(2)))
            width //= 2
            self.decoders.append(_stage(width, blocks))
        self.out_channels = 4 if cfg.mask_gate else 3
        self.head = nn.Conv2d(width, self.out_channels * cfg.stem**2, 3, padding=1)
        self.unstem = nn.PixelShuffle(cfg.stem)
        if cfg.residual:
            # As the ViT: the correction (and the mask logits: a half-open gate) starts at zero.
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    def forward(self, image: torch.Tensor, return_mask_logits: bool = False):
        """The restored image; with `return_mask_logits` (training) also the gate's logits [B,1,H,W]."""
        _, _, h, w = image.shape
        torch._check(h % self.multiple == 0)
        torch._check(w % self.multiple == 0)
        x = self.intro(image)
        skips = []
        for encoder, down in zip(self.encoders, self.downs, strict=True):
            x = encoder(x)
            skips.append(x)
            x = down(x)
        x = self.middle(x)
        for up, decoder, skip in zip(self.ups, self.decoders, reversed(skips), strict=True):
            x = decoder(up(x) + skip)
        out = self.unstem(self.head(x)).to(image.dtype)
        return restore_from_head(image, out, self.cfg, return_mask_logits)
