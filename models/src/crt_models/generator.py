"""The CRT generator: a ViT image-to-image restorer (paper section III-B).

    image [B,3,H,W] in [0,1]
      -> SPT (image + 4 half-patch diagonal shifts, LayerNorm, Linear)  -> tokens [B, N, D]
      -> depth x pre-norm Block (LSA attention with 2-D RoPE on q, k; MLP)
      -> LayerNorm -> Linear head to patch pixels [B, N, 3*p*p]  (4*p*p with `mask_gate`)
      -> unpatchify -> (+ input, when `residual`) -> clamp to [0,1]

With `mask_gate` the head also predicts, per pixel, how likely that pixel is corrupted, and the
correction is scaled by it: `restored = input + sigmoid(mask_logit) * correction`. Training
supervises the mask with where the corrupted frame differs from the clean one (`crt-train`).

Any H, W that are multiples of the patch work: RoPE angles are computed from the token grid at run
time and nothing else depends on the sequence length.

Presets (timm-style named configs) live in `PRESETS`. The paper gives no layer counts; it says it
scaled the 64x64 base model of Verma et al. up "with wider tokens, more blocks and more heads".
`libero` and `metaworld` are our reading of that; `cpu-small` is what trains on 2 CPU cores.
`conv-*` are the convolutional family (`conv_restorer.py`, ours); `build_generator` makes either
from its config, `config_from_dict` reads either back from a checkpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
from torch import nn

from .conv_restorer import FAMILY as CONV_FAMILY
from .conv_restorer import ConvConfig, ConvRestorer
from .layers import Block, ShiftedPatchTokenization, restore_from_head, rope_2d, unpatchify


@dataclass(frozen=True)
class GeneratorConfig:
    patch: int = 8
    dim: int = 192
    depth: int = 4
    heads: int = 6
    mlp_ratio: float = 2.0
    dropout: float = 0.0
    lsa: bool = True
    rope: bool = True
    rope_base: float = 100.0
    # Predict a correction added to the input instead of the image itself. Not in the paper: it
    # makes the identity the starting point, which short CPU training runs need to beat the input.
    residual: bool = True
    # The native frame size the preset is meant for (exported as metadata; any multiple works).
    image_size: int = 128
    # Gate the residual correction by a predicted per-pixel corruption mask. Not in the paper: a
    # corruption that touches few pixels (water drops) is only worth restoring if everything else
    # passes through untouched, and a sigmoid gate can shut to ~0 where a free correction head
    # keeps small errors. Needs `residual`.
    mask_gate: bool = False

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this: the patch."""
        return self.patch

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, GeneratorConfig | ConvConfig] = {
    # The test/fixture model: a few hundred KB.
    "tiny": GeneratorConfig(patch=8, dim=32, depth=2, heads=2, mlp_ratio=2.0, image_size=64),
    # Trains at tens of img/s on crops on 2 CPU cores; ~1.9 M parameters.
    "cpu-small": GeneratorConfig(patch=8, dim=192, depth=4, heads=6, mlp_ratio=2.0, image_size=128),
    # Paper scale. 360 / 12 = 30 and 480 / 16 = 30: a 30 x 30 token grid at the native resolution.
    "libero": GeneratorConfig(patch=12, dim=768, depth=12, heads=12, mlp_ratio=4.0, image_size=360),
    "metaworld": GeneratorConfig(patch=16, dim=1024, depth=16, heads=16, mlp_ratio=4.0, image_size=480),
    # The convolutional family: a test-sized one, and one for 120-128² frames on 2 CPU cores (0.73 M
    # parameters; measured on 2 vCPUs, 1 thread: ~17 ms for two 120² frames in ONNX Runtime, like
    # cpu-small's ~19 ms, and ~290 ms per training step of 8 x 96² crops against its ~175 ms).
    "conv-tiny": ConvConfig(stem=2, width=8, enc_blocks=(1, 1), middle_blocks=1, dec_blocks=(1, 1), image_size=64),
    "conv-small": ConvConfig(stem=4, width=64, enc_blocks=(2,), middle_blocks=4, dec_blocks=(2,)),
    # Half the stem, two levels: 2x2 pixel cells at the top level, so the head predicts each pixel
    # from features that saw it at twice conv-small's resolution. With two middle blocks, trained on
    # sigma = 0.2 noise alone for 4 minutes on one thread (as many steps as conv-small), it reached
    # 27.2 dB where conv-small reached 25.6 (models/runs/noise-probe); shipped as metaworld.onnx.
    "conv-fine": ConvConfig(stem=2, width=32, enc_blocks=(1, 1), middle_blocks=4, dec_blocks=(1, 1)),
}


def get_config(preset: str, **overrides) -> GeneratorConfig | ConvConfig:
    if preset not in PRESETS:
        raise KeyError(f"unknown generator preset {preset!r}; valid: {', '.join(PRESETS)}")
    return replace(PRESETS[preset], **overrides)


def config_from_dict(values: dict) -> GeneratorConfig | ConvConfig:
    """A generator config as `to_dict` wrote it (a ViT where no family is named: older checkpoints)."""
    if values.get("family") == CONV_FAMILY:
        return ConvConfig(**values)
    return GeneratorConfig(**values)


def build_generator(cfg: GeneratorConfig | ConvConfig) -> nn.Module:
    """The restorer a config describes: the paper's ViT or the convolutional one."""
    return ConvRestorer(cfg) if isinstance(cfg, ConvConfig) else CRTGenerator(cfg)


class CRTGenerator(nn.Module):
    def __init__(self, cfg: GeneratorConfig):
        super().__init__()
        self.cfg = cfg
        self.patch = cfg.patch
        self.multiple = cfg.patch
        self.spt = ShiftedPatchTokenization(cfg.patch, cfg.dim)
        self.blocks = nn.ModuleList(
            Block(cfg.dim, cfg.heads, cfg.mlp_ratio, lsa=cfg.lsa, rope=cfg.rope, dropout=cfg.dropout)
            for _ in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(cfg.dim)
        if cfg.mask_gate and not cfg.residual:
            raise ValueError("mask_gate gates the residual correction: it needs residual=True")
        self.out_channels = 4 if cfg.mask_gate else 3
        self.head = nn.Linear(cfg.dim, self.out_channels * cfg.patch * cfg.patch)
        self.apply(self._init_weights)
        if cfg.residual:
            # Start exactly at the identity: the correction head outputs zeros (the mask logits
            # too: a half-open gate, so both the gate and the correction get gradients).
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

    # Windowed inference (set by crt-export --window): the frame is cut into window x window tiles that
    # are restored independently (attention within a tile), as the model saw crops in training. It keeps
    # the cost linear in the frame area: cpu-small at 480x480 is ~20 s/frame in ORT with global attention.
    window: int | None = None

    def forward(self, image: torch.Tensor, return_mask_logits: bool = False):
        """The restored image; with `return_mask_logits` (training) also the gate's logits [B,1,H,W]."""
        if return_mask_logits:
            return self._restore(image, return_mask_logits=True)
        t = self.window
        if t:
            b, c, h, w = image.shape
            torch._check(h % t == 0)
            torch._check(w % t == 0)
            tiles = image.reshape(b, c, h // t, t, w // t, t).permute(0, 2, 4, 1, 3, 5).reshape(-1, c, t, t)
            out = self._restore(tiles)
            out = out.reshape(b, h // t, w // t, c, t, t).permute(0, 3, 1, 4, 2, 5)
            return out.reshape(b, c, h, w)
        return self._restore(image)

    def _restore(self, image: torch.Tensor, return_mask_logits: bool = False):
        _, _, h, w = image.shape
        p = self.patch
        torch._check(h % p == 0)
        torch._check(w % p == 0)
        x = self.spt(image)
        rope = rope_2d(h // p, w // p, self.cfg.dim // self.cfg.heads, self.cfg.rope_base,
                       device=image.device, dtype=x.dtype)
        for block in self.blocks:
            x = block(x, rope)
        out = unpatchify(self.head(self.norm(x)), p, h, w, self.out_channels).to(image.dtype)
        return restore_from_head(image, out, self.cfg, return_mask_logits)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
