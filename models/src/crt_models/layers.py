"""Building blocks of the CRT (paper section III-B), reused by the generator and the discriminator.

- `ShiftedPatchTokenization` (SPT): the image plus four half-patch diagonal shifts, concatenated
  on channels, cut into patches, LayerNorm, linear projection (Lee et al., "Vision Transformer for
  Small-Size Datasets", 2021).
- `rope_2d` / `apply_rope`: 2-D rotary position embeddings on queries and keys. Half of each
  head's channels rotate with the patch row, the other half with the patch column; the angles are
  computed from the grid size at run time, so there is no maximum sequence length.
- `LocalitySelfAttention` (LSA): a learnable softmax temperature and the diagonal of the score
  matrix masked, so a token cannot attend to itself.
- `Block`: a pre-norm transformer block (x + attn(norm(x)), x + mlp(norm(x))).

Shapes: images are [B, C, H, W]; tokens are [B, N, D] with N = (H / p) * (W / p) in row-major order.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def patchify(x: torch.Tensor, patch: int) -> torch.Tensor:
    """[B, C, H, W] -> [B, N, C * p * p], patches in row-major order, pixels (c, py, px) inside."""
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // patch, patch, w // patch, patch)
    x = x.permute(0, 2, 4, 1, 3, 5)
    return x.reshape(b, (h // patch) * (w // patch), c * patch * patch)


def unpatchify(tokens: torch.Tensor, patch: int, h: int, w: int, channels: int = 3) -> torch.Tensor:
    """Inverse of `patchify`: [B, N, C * p * p] -> [B, C, H, W]."""
    b = tokens.shape[0]
    x = tokens.reshape(b, h // patch, w // patch, channels, patch, patch)
    x = x.permute(0, 3, 1, 4, 2, 5)
    return x.reshape(b, channels, h, w)


def diagonal_shifts(x: torch.Tensor, shift: int) -> list[torch.Tensor]:
    """The four diagonal shifts of SPT (left-up, right-up, left-down, right-down), zero filled.

    `out[..., i, j] = x[..., i + dy, j + dx]` for (dy, dx) in (±shift, ±shift), 0 where that falls
    outside the image. Written as pad + slice so it exports to ONNX with symbolic H and W.
    """
    s = shift
    padded = F.pad(x, (s, s, s, s))
    h, w = x.shape[-2], x.shape[-1]
    out = []
    for dy, dx in ((-s, -s), (-s, s), (s, -s), (s, s)):
        out.append(padded[..., s + dy : s + dy + h, s + dx : s + dx + w])
    return out


class ShiftedPatchTokenization(nn.Module):
    """SPT: concat(x, 4 diagonal half-patch shifts) -> patches -> LayerNorm -> Linear."""

    def __init__(self, patch: int, dim: int, in_chans: int = 3):
        super().__init__()
        self.patch = patch
        self.shift = patch // 2
        patch_dim = 5 * in_chans * patch * patch
        self.norm = nn.LayerNorm(patch_dim)
        self.proj = nn.Linear(patch_dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.cat([x, *diagonal_shifts(x, self.shift)], dim=1)
        return self.proj(self.norm(patchify(x, self.patch)))


class PatchEmbed(nn.Module):
    """Plain ViT patch embedding (a strided convolution), used by the discriminator."""

    def __init__(self, patch: int, dim: int, in_chans: int = 3):
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, kernel_size=patch, stride=patch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


def rope_2d(grid_h: int, grid_w: int, head_dim: int, base: float = 100.0, device=None, dtype=None):
    """cos, sin tables [N, head_dim] for a grid_h x grid_w token grid (row-major).

    The first half of the channels carries the row angle, the second half the column angle; within
    each half, channel pairs (j, j + quarter) share one frequency (the "rotate half" layout).
    """
    if head_dim % 4:
        raise ValueError(f"2-D RoPE needs a head dim divisible by 4, got {head_dim}")
    quarter = head_dim // 4
    inv_freq = 1.0 / (base ** (torch.arange(quarter, device=device, dtype=torch.float32) / quarter))
    rows = torch.arange(grid_h, device=device, dtype=torch.float32)
    cols = torch.arange(grid_w, device=device, dtype=torch.float32)
    ang_r = rows[:, None] * inv_freq[None, :]  # [Hp, q]
    ang_c = cols[:, None] * inv_freq[None, :]  # [Wp, q]
    ang_r = ang_r[:, None, :].expand(grid_h, grid_w, quarter)
    ang_c = ang_c[None, :, :].expand(grid_h, grid_w, quarter)
    ang = torch.cat([ang_r, ang_r, ang_c, ang_c], dim=-1).reshape(grid_h * grid_w, head_dim)
    cos, sin = ang.cos(), ang.sin()
    if dtype is not None:
        cos, sin = cos.to(dtype), sin.to(dtype)
    return cos, sin


def _rotate_half(x: torch.Tensor) -> torch.Tensor:
    """Within each half of the channels: (a, b) -> (-b, a)."""
    d = x.shape[-1]
    q = d // 4
    r1, r2, c1, c2 = x[..., :q], x[..., q : 2 * q], x[..., 2 * q : 3 * q], x[..., 3 * q :]
    return torch.cat([-r2, r1, -c2, c1], dim=-1)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate x [..., N, head_dim] by the position angles: a rotation, so norms are preserved."""
    return x * cos + _rotate_half(x) * sin


class LocalitySelfAttention(nn.Module):
    """Multi-head self-attention with LSA (learnable temperature, masked diagonal) and 2-D RoPE.

    With `lsa=False` it is plain scaled dot-product attention (the ablation switch).
    """

    def __init__(self, dim: int, heads: int, lsa: bool = True, rope: bool = True, dropout: float = 0.0):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.head_dim = dim // heads
        self.lsa = lsa
        self.rope = rope
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.dropout = dropout
        # LSA: the temperature starts at the usual 1/sqrt(d) and is learned (kept as a log).
        init = math.log(self.head_dim**-0.5)
        self.log_scale = nn.Parameter(torch.tensor(init), requires_grad=lsa)

    def forward(self, x: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        b, n, d = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]  # [B, heads, N, head_dim]
        if self.rope and rope is not None:
            cos, sin = rope
            q, k = apply_rope(q, cos, sin), apply_rope(k, cos, sin)
        q = q * self.log_scale.exp().to(q.dtype)
        mask = None
        if self.lsa:
            # True = may attend. The diagonal is off: each token must look at its neighbours.
            mask = ~torch.eye(n, dtype=torch.bool, device=x.device)
        p = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p, scale=1.0)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))

    def scores(self, x: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """The attention probabilities [B, heads, N, N] (for tests and inspection)."""
        b, n, _ = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k = qkv[0], qkv[1]
        if self.rope and rope is not None:
            q, k = apply_rope(q, *rope), apply_rope(k, *rope)
        s = (q @ k.transpose(-2, -1)) * self.log_scale.exp()
        if self.lsa:
            s = s.masked_fill(torch.eye(n, dtype=torch.bool, device=x.device), float("-inf"))
        return s.softmax(-1)


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(LN(x)), then x + mlp(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0, lsa: bool = True, rope: bool = True,
                 dropout: float = 0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = LocalitySelfAttention(dim, heads, lsa=lsa, rope=rope, dropout=dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), dropout=dropout)

    def forward(self, x: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), rope)
        return x + self.mlp(self.norm2(x))


def restore_from_head(image: torch.Tensor, out: torch.Tensor, cfg, return_mask_logits: bool = False):
    """A generator head's output [B,3(+1),H,W] as the restored frame, the same for every family:
    with `cfg.mask_gate` the 4th channel is the gate's logits and scales the correction; with
    `cfg.residual` the correction is added to the input; clamped to [0,1]."""
    mask_logits = None
    if cfg.mask_gate:
        out, mask_logits = out[:, :3], out[:, 3:]
        out = torch.sigmoid(mask_logits) * out
    if cfg.residual:
        out = image + out
    out = out.clamp(0.0, 1.0)
    return (out, mask_logits) if return_mask_logits else out
