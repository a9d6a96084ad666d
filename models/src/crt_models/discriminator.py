"""The CRT discriminator (paper section III-C): patch embedding, transformer blocks, MLP head.

It mirrors the generator's design (the same pre-norm blocks with LSA and 2-D RoPE) but classifies:
tokens are mean-pooled after the last block and an MLP maps them to one validity logit per image
(train with `BCEWithLogitsLoss`; sigmoid(logit) is the probability that the image is a clean frame).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
from torch import nn

from .layers import Block, PatchEmbed, rope_2d


@dataclass(frozen=True)
class DiscriminatorConfig:
    patch: int = 16
    dim: int = 128
    depth: int = 3
    heads: int = 4
    mlp_ratio: float = 2.0
    lsa: bool = True
    rope: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, DiscriminatorConfig] = {
    "tiny": DiscriminatorConfig(patch=8, dim=32, depth=1, heads=2),
    "cpu-small": DiscriminatorConfig(patch=16, dim=128, depth=3, heads=4),
    # The convolutional generators are judged by the same critics as the ViTs they are compared with.
    "conv-tiny": DiscriminatorConfig(patch=8, dim=32, depth=1, heads=2),
    "conv-small": DiscriminatorConfig(patch=16, dim=128, depth=3, heads=4),
    "conv-fine": DiscriminatorConfig(patch=16, dim=128, depth=3, heads=4),
    "libero": DiscriminatorConfig(patch=24, dim=384, depth=6, heads=6),
    "metaworld": DiscriminatorConfig(patch=32, dim=384, depth=6, heads=6),
}


def get_config(preset: str, **overrides) -> DiscriminatorConfig:
    if preset not in PRESETS:
        raise KeyError(f"unknown discriminator preset {preset!r}; valid: {', '.join(PRESETS)}")
    return replace(PRESETS[preset], **overrides)


class CRTDiscriminator(nn.Module):
    def __init__(self, cfg: DiscriminatorConfig):
        super().__init__()
        self.cfg = cfg
        self.embed = PatchEmbed(cfg.patch, cfg.dim)
        self.blocks = nn.ModuleList(
            Block(cfg.dim, cfg.heads, cfg.mlp_ratio, lsa=cfg.lsa, rope=cfg.rope) for _ in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(cfg.dim)
        self.head = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.GELU(), nn.Linear(cfg.dim, 1))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """[B,3,H,W] in [0,1] -> validity logits [B]."""
        _, _, h, w = image.shape
        p = self.cfg.patch
        x = self.embed(image * 2.0 - 1.0)
        rope = rope_2d(h // p, w // p, self.cfg.dim // self.cfg.heads, device=image.device, dtype=x.dtype)
        for block in self.blocks:
            x = block(x, rope)
        return self.head(self.norm(x).mean(dim=1)).squeeze(-1)
