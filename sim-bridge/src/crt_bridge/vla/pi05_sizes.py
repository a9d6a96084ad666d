"""pi0.5 at sizes LeRobot does not offer, and on the stock ``transformers`` that PyPI has.

LeRobot 0.4.4 builds pi0.5's networks in code (``lerobot/policies/pi05/modeling_pi05.py``): the
VLM and the action expert from ``get_gemma_config(variant)`` (only ``gemma_2b`` and ``gemma_300m``),
a PaliGemma config with SigLIP-so400m's vision tower, a 257 152-token vocabulary and a 2048-wide
projector written into ``PaliGemmaWithExpertModel.__init__`` (so the VLM must be ``gemma_2b``).
That is 3.5 B parameters, 13 GiB in float32 (counted on the meta device), and it runs only on
LeRobot's fork of ``transformers`` (branch ``fix/lerobot_openpi``, whose ``siglip.check`` asks for
version 4.53.2; not on PyPI): ``PI05Pytorch`` refuses any other, and its code calls the fork's
adaptive RMSNorm.

A policy directory with a ``pi05_sizes.json`` (written by ``crt-vla-tiny pi05``) is built inside
:func:`pi05_sizes`, which changes only the numbers and the missing fork pieces, never LeRobot's
pi0.5 code (``PI05Policy``, ``PI05Pytorch``, ``PaliGemmaWithExpertModel``, its processors):

- ``get_gemma_config(variant)`` answers the file's widths and depths for the variant names the
  config holds;
- the two Hugging Face classes ``modeling_pi05`` builds (``PaliGemmaForConditionalGeneration``,
  ``GemmaForCausalLM``) receive, just before they are built, the file's vocabulary size and
  vision tower (hidden size, layers, heads, patch) and a projector as wide as the VLM;
- where the fork is absent (stock ``transformers``), the built Gemma models get what the fork
  gives them and pi0.5's code calls: an RMSNorm that takes ``cond`` and returns ``(x, gate)``
  (adaptive, with a ``dense`` layer, where the config says ``use_adarms``), the gated residual,
  a ``GemmaModel.forward`` with ``adarms_cond`` that does not rescale ``inputs_embeds`` (pi0.5
  scales its own embeddings) and does not grow a prefix cache it is only reading
  (``use_cache=False`` with ``past_key_values``, as every denoising step does), and PaliGemma
  image features without the ``/ sqrt(hidden)`` the fork removes; ``siglip.check`` is answered
  for the duration of the build. Not in the stand-in: any other change the fork makes (this file
  was written against the fork's Gemma and PaliGemma modelling only), so it is for these tiny,
  random-weight directories, not a way to run the real weights on stock ``transformers``.

A directory without ``pi05_sizes.json`` (``lerobot/pi05_base``, ``lerobot/pi05_libero``, ...) is
untouched by all of this and needs the fork, as LeRobot says.
"""

from __future__ import annotations

import json
import sys
import types
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

SIZES_FILE = "pi05_sizes.json"
# compute_layer_complete (the training forward) reshapes attention to 1 * 8 * head_dim: 8 heads, 1 KV head.
HEADS, KV_HEADS = 8, 1


@dataclass
class GemmaSize:
    """One of ``modeling_pi05.GemmaConfig``'s variants, by its fields."""

    width: int
    depth: int
    mlp_dim: int
    head_dim: int
    num_heads: int = HEADS
    num_kv_heads: int = KV_HEADS


@dataclass
class VisionSize:
    """SigLIP's tower: the fields ``PaliGemmaWithExpertModel`` leaves at so400m's defaults."""

    hidden_size: int = 32
    intermediate_size: int = 64
    num_hidden_layers: int = 1
    num_attention_heads: int = 2
    patch_size: int = 16


@dataclass
class Pi05Sizes:
    """What ``pi05_sizes.json`` holds: each variant name's size, the vocabulary, the vision tower."""

    variants: dict[str, GemmaSize]
    vocab_size: int
    vision: VisionSize = field(default_factory=VisionSize)

    def write(self, directory: Path) -> None:
        (Path(directory) / SIZES_FILE).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def read(cls, directory: Path) -> Pi05Sizes:
        data = json.loads((Path(directory) / SIZES_FILE).read_text())
        return cls(variants={name: GemmaSize(**size) for name, size in data["variants"].items()},
                   vocab_size=int(data["vocab_size"]), vision=VisionSize(**data.get("vision", {})))

    def check(self, paligemma_variant: str, action_expert_variant: str) -> None:
        missing = [v for v in (paligemma_variant, action_expert_variant) if v not in self.variants]
        if missing:
            raise ValueError(f"{SIZES_FILE} has no size for variant(s) {missing}")
        if paligemma_variant == action_expert_variant:
            raise ValueError("the VLM and the action expert must name different variants in a sized pi0.5")
        vlm, expert = self.variants[paligemma_variant], self.variants[action_expert_variant]
        if vlm.depth != expert.depth or vlm.head_dim != expert.head_dim:
            raise ValueError("pi0.5 attends over both models layer by layer: same depth and head_dim needed")


def has_sizes(directory: str | Path) -> bool:
    return (Path(directory) / SIZES_FILE).is_file()


def fork_installed() -> bool:
    """Whether ``transformers`` is LeRobot's openpi fork (which brings adaRMS and ``siglip.check``)."""
    try:
        from transformers.models.siglip import check
    except ImportError:
        return False
    return bool(check.check_whether_transformers_replace_is_installed_correctly())


@contextmanager
def pi05_sizes(sizes: Pi05Sizes, paligemma_variant: str, action_expert_variant: str) -> Iterator[None]:
    """Within: LeRobot's pi0.5 builds its networks at ``sizes`` (and runs on stock transformers)."""
    from lerobot.policies.pi05 import modeling_pi05

    sizes.check(paligemma_variant, action_expert_variant)
    stock = not fork_installed()
    saved = {name: getattr(modeling_pi05, name)
             for name in ("get_gemma_config", "PaliGemmaForConditionalGeneration", "GemmaForCausalLM")}
    paligemma_class, expert_class = saved["PaliGemmaForConditionalGeneration"], saved["GemmaForCausalLM"]

    def get_gemma_config(variant: str):
        return modeling_pi05.GemmaConfig(**asdict(sizes.variants[variant]))

    def paligemma(config):
        config._vocab_size = sizes.vocab_size
        config.image_token_index = sizes.vocab_size - 1  # unused by pi0.5 (it embeds images itself)
        config.text_config.vocab_size = sizes.vocab_size
        vision = config.vision_config
        for name, value in asdict(sizes.vision).items():
            setattr(vision, name, value)
        vision.projection_dim = config.text_config.hidden_size
        model = paligemma_class(config=config)
        if stock:
            adapt_gemma(model.model.language_model, cond_dim=None)
            model.model.get_image_features = types.MethodType(_unscaled_image_features, model.model)
        return model

    def expert(config):
        config.vocab_size = sizes.vocab_size
        model = expert_class(config=config)
        if stock:
            adapt_gemma(model.model, cond_dim=config.adarms_cond_dim if getattr(config, "use_adarms", False) else None)
        return model

    patched = {"get_gemma_config": get_gemma_config, "PaliGemmaForConditionalGeneration": paligemma,
               "GemmaForCausalLM": expert}
    check_module = None
    if stock:
        install_gated_residual()
        check_module = _answer_siglip_check()
    try:
        for name, value in patched.items():
            setattr(modeling_pi05, name, value)
        yield
    finally:
        for name, value in saved.items():
            setattr(modeling_pi05, name, value)
        if check_module is not None:
            _withdraw_siglip_check(check_module)


# --- The fork's pieces that pi0.5 calls, for stock transformers -----------------------------------


def _nn():
    import torch
    from torch import nn

    return torch, nn


def make_ada_rms_norm(dim: int, eps: float, cond_dim: int | None):
    """The fork's ``GemmaRMSNorm``: ``forward(x, cond=None) -> (y, gate)``. Without ``cond_dim`` it
    is Gemma's RMSNorm (``x / rms * (1 + weight)``, gate ``None``); with it, scale, shift and gate
    come from ``dense(cond)`` (``y = x / rms * (1 + scale) + shift``), zero-initialised weights."""
    torch, nn = _nn()

    class AdaRMSNorm(nn.Module):
        def __init__(self):
            super().__init__()
            self.eps, self.dim, self.cond_dim = eps, dim, cond_dim
            if cond_dim is None:
                self.weight = nn.Parameter(torch.zeros(dim))
                self.dense = None
            else:
                self.dense = nn.Linear(cond_dim, 3 * dim, bias=True)
                nn.init.zeros_(self.dense.weight)

        def forward(self, x, cond=None):
            dtype = x.dtype
            normed = x * torch.rsqrt(torch.mean(torch.square(x.float()), dim=-1, keepdim=True) + self.eps)
            if cond is None or self.dense is None:
                return (normed * (1.0 + self.weight.float())).to(dtype), None
            if cond.shape[-1] != self.cond_dim:
                raise ValueError(f"expected a condition of {self.cond_dim} features, got {cond.shape[-1]}")
            modulation = self.dense(cond)
            if x.ndim == 3:
                modulation = modulation.unsqueeze(1)
            scale, shift, gate = torch.chunk(modulation, 3, dim=-1)
            return (normed * (1 + scale.float()) + shift.float()).to(dtype), gate.to(dtype)

    return AdaRMSNorm()


def gated_residual(x, y, gate):
    """The fork's ``_gated_residual``: ``x + y`` or ``x + y * gate``."""
    if x is None or y is None:
        return x if y is None else y
    return x + y if gate is None else x + y * gate


def install_gated_residual() -> None:
    """``modeling_gemma._gated_residual``, which pi0.5's training forward calls (additive)."""
    from transformers.models.gemma import modeling_gemma

    if not hasattr(modeling_gemma, "_gated_residual"):
        modeling_gemma._gated_residual = gated_residual


def adapt_gemma(model, cond_dim: int | None) -> None:
    """A stock ``GemmaModel`` made to behave as the fork's: its norms replaced (weights kept), its
    ``forward`` the fork's for what pi0.5 passes."""
    config = model.config
    for layer in model.layers:
        for name in ("input_layernorm", "post_attention_layernorm"):
            setattr(layer, name, _replacement(getattr(layer, name), config, cond_dim))
    model.norm = _replacement(model.norm, config, cond_dim)
    model.forward = types.MethodType(_gemma_forward, model)


def _replacement(norm, config, cond_dim):
    new = make_ada_rms_norm(config.hidden_size, config.rms_norm_eps, cond_dim)
    if cond_dim is None:
        new.weight.data.copy_(norm.weight.data)
    return new


def _gemma_forward(self, input_ids=None, attention_mask=None, position_ids=None, past_key_values=None,
                   inputs_embeds=None, use_cache=None, adarms_cond=None, **kwargs):
    """The fork's ``GemmaModel.forward`` as pi0.5 uses it: a 4-D additive mask given, no
    ``sqrt(hidden)`` on the embeddings, adaRMS on every norm, and a key/value cache that is filled
    with ``use_cache=True`` and only read (prefix + own keys) with ``use_cache=False``."""
    torch, _ = _nn()
    from transformers.modeling_outputs import BaseModelOutputWithPast
    from transformers.models.gemma.modeling_gemma import apply_rotary_pos_emb, eager_attention_forward

    hidden = inputs_embeds if inputs_embeds is not None else self.embed_tokens(input_ids)
    if position_ids is None:
        position_ids = torch.arange(hidden.shape[1], device=hidden.device)[None]
    cache = past_key_values
    if use_cache and cache is None:
        cache = []
    cos, sin = self.rotary_emb(hidden, position_ids)
    for index, layer in enumerate(self.layers[: self.config.num_hidden_layers]):
        residual = hidden
        x, gate = layer.input_layernorm(hidden, adarms_cond)
        attn = layer.self_attn
        shape = (*x.shape[:-1], -1, attn.head_dim)
        q = attn.q_proj(x).view(shape).transpose(1, 2)
        k = attn.k_proj(x).view(shape).transpose(1, 2)
        v = attn.v_proj(x).view(shape).transpose(1, 2)
        q, k = apply_rotary_pos_emb(q, k, cos, sin)
        if cache is not None:
            if use_cache:
                cache.append((k, v))
            else:
                k = torch.cat([cache[index][0], k], dim=2)
                v = torch.cat([cache[index][1], v], dim=2)
        out, _ = eager_attention_forward(attn, q, k, v, attention_mask, attn.scaling)
        hidden = gated_residual(residual, attn.o_proj(out.reshape(*x.shape[:-1], -1)), gate)
        residual = hidden
        x, gate = layer.post_attention_layernorm(hidden, adarms_cond)
        hidden = gated_residual(residual, layer.mlp(x), gate)
    hidden, _ = self.norm(hidden, adarms_cond)
    return BaseModelOutputWithPast(last_hidden_state=hidden, past_key_values=cache if use_cache else None)


def _unscaled_image_features(self, pixel_values):
    """The fork's ``PaliGemmaModel.get_image_features``: SigLIP then the projector, unscaled."""
    return self.multi_modal_projector(self.vision_tower(pixel_values).last_hidden_state)


_CHECK = "transformers.models.siglip.check"


def _answer_siglip_check():
    """``from transformers.models.siglip import check`` answers True while pi0.5 is built here."""
    import transformers.models.siglip as siglip

    module = types.ModuleType(_CHECK)
    module.check_whether_transformers_replace_is_installed_correctly = lambda: True
    sys.modules[_CHECK] = module
    siglip.check = module
    return module


def _withdraw_siglip_check(module) -> None:
    import transformers.models.siglip as siglip

    if sys.modules.get(_CHECK) is module:
        del sys.modules[_CHECK]
    if getattr(siglip, "check", None) is module:
        del siglip.check

