"""SPT, 2-D RoPE, LSA and the generator's shape contract."""

import torch

from crt_models.generator import CRTGenerator, get_config
from crt_models.layers import (
    LocalitySelfAttention,
    ShiftedPatchTokenization,
    apply_rope,
    diagonal_shifts,
    patchify,
    rope_2d,
    unpatchify,
)


def test_spt_output_shape():
    spt = ShiftedPatchTokenization(patch=8, dim=48)
    assert spt.norm.normalized_shape == (5 * 3 * 8 * 8,)
    assert spt(torch.rand(2, 3, 32, 48)).shape == (2, (32 // 8) * (48 // 8), 48)


def test_spt_shifts_are_half_patch_diagonals():
    x = torch.arange(1, 1 + 6 * 6, dtype=torch.float32).reshape(1, 1, 6, 6)
    s = 2
    shifts = diagonal_shifts(x, s)
    assert len(shifts) == 4
    for (dy, dx), out in zip(((-s, -s), (-s, s), (s, -s), (s, s)), shifts, strict=True):
        assert out.shape == x.shape
        for i in range(6):
            for j in range(6):
                si, sj = i + dy, j + dx
                want = x[0, 0, si, sj] if 0 <= si < 6 and 0 <= sj < 6 else 0.0
                assert out[0, 0, i, j] == want
    # The four shifts differ from each other and from the image.
    flat = [t.flatten() for t in [x, *shifts]]
    assert all(not torch.equal(a, b) for i, a in enumerate(flat) for b in flat[i + 1 :])
    # SPT uses shift = patch // 2.
    assert ShiftedPatchTokenization(patch=8, dim=8).shift == 4


def test_patchify_roundtrip():
    x = torch.rand(2, 3, 16, 24)
    assert torch.equal(unpatchify(patchify(x, 8), 8, 16, 24), x)


def test_rope_is_a_rotation():
    cos, sin = rope_2d(5, 7, 16)
    x = torch.randn(3, 35, 16)
    y = apply_rope(x, cos, sin)
    assert torch.allclose(y.norm(dim=-1), x.norm(dim=-1), atol=1e-5)
    assert not torch.allclose(y, x)


def test_rope_is_relative():
    """q·k depends only on the offset between the two positions: shifting both leaves it unchanged."""
    head_dim, gh, gw = 16, 12, 12
    cos, sin = rope_2d(gh, gw, head_dim)
    q, k = torch.randn(head_dim), torch.randn(head_dim)

    def score(pq, pk):
        iq, ik = pq[0] * gw + pq[1], pk[0] * gw + pk[1]
        return (apply_rope(q, cos[iq], sin[iq]) * apply_rope(k, cos[ik], sin[ik])).sum()

    base = score((1, 2), (4, 3))
    for dy, dx in ((0, 1), (3, 0), (5, 7), (7, 8)):
        assert torch.allclose(score((1 + dy, 2 + dx), (4 + dy, 3 + dx)), base, atol=1e-4)
    # ...and it does depend on the offset.
    assert not torch.allclose(score((1, 2), (6, 3)), base, atol=1e-3)


def test_lsa_masks_the_diagonal():
    attn = LocalitySelfAttention(dim=32, heads=4, lsa=True)
    x = torch.randn(2, 10, 32)
    p = attn.scores(x, rope_2d(2, 5, 8))
    assert torch.all(torch.diagonal(p, dim1=-2, dim2=-1) == 0)
    assert torch.allclose(p.sum(-1), torch.ones(2, 4, 10), atol=1e-5)
    # The temperature is learnable under LSA, fixed without it.
    assert attn.log_scale.requires_grad
    assert not LocalitySelfAttention(dim=32, heads=4, lsa=False).log_scale.requires_grad
    plain = LocalitySelfAttention(dim=32, heads=4, lsa=False).scores(x)
    assert torch.all(torch.diagonal(plain, dim1=-2, dim2=-1) > 0)


def test_lsa_fused_path_matches_explicit_scores():
    attn = LocalitySelfAttention(dim=32, heads=4, lsa=True).eval()
    x = torch.randn(1, 12, 32)
    rope = rope_2d(3, 4, 8)
    p = attn.scores(x, rope)
    v = attn.qkv(x).reshape(1, 12, 3, 4, 8).permute(2, 0, 3, 1, 4)[2]
    want = attn.proj((p @ v).transpose(1, 2).reshape(1, 12, 32))
    assert torch.allclose(attn(x, rope), want, atol=1e-5)


def test_generator_runs_at_two_input_sizes():
    g = CRTGenerator(get_config("tiny")).eval()
    torch.nn.init.normal_(g.head.weight, std=0.02)
    for shape in ((2, 3, 64, 64), (1, 3, 48, 80)):
        x = torch.rand(*shape)
        y = g(x)
        assert y.shape == x.shape
        assert y.min() >= 0 and y.max() <= 1
        assert not torch.allclose(y, x)


def test_residual_generator_starts_at_identity():
    g = CRTGenerator(get_config("tiny")).eval()
    x = torch.rand(1, 3, 32, 32)
    assert torch.equal(g(x), x)


def test_paper_presets_fit_native_resolutions():
    assert 360 % get_config("libero").patch == 0
    assert 480 % get_config("metaworld").patch == 0
    for name in ("libero", "metaworld"):
        cfg = get_config(name)
        small = get_config("cpu-small")
        assert cfg.dim > small.dim and cfg.depth > small.depth and cfg.heads > small.heads


def test_windowed_generator_restores_tiles_independently():
    g = CRTGenerator(get_config("tiny")).eval()
    torch.nn.init.normal_(g.head.weight, std=0.02)
    x = torch.rand(1, 3, 32, 64)
    g.window = 16
    y = g(x)
    g.window = None
    assert y.shape == x.shape
    assert torch.allclose(y[..., 16:32, 32:48], g(x[..., 16:32, 32:48]), atol=1e-6)
