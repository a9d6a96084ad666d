"""``crt-vla-tiny smolvla|pi05 OUT``: SmolVLA and pi0.5 policy directories made here, offline.

Nothing comes from the hub. Each directory is a LeRobot checkpoint (``config.json``,
``model.safetensors``, ``policy_preprocessor.json`` / ``policy_postprocessor.json`` with their
statistics, no pickle) of LeRobot's own policy class, built by LeRobot's own code at a size two
CPU cores load in seconds, with random weights; ``crt-vla --policy.path OUT`` loads it like any
other checkpoint (:func:`crt_bridge.vla.policy.load_policy`). Its inputs are what crt-vla gives a
Meta-World policy: ``observation.images.<camera>`` and ``observation.state`` (hand xyz +
gripper, 4 floats), a 4-float action.

- **smolvla**: ``OUT/vlm/`` is a SmolVLM (Idefics3-style) model directory the way the hub's
  ``HuggingFaceTB/SmolVLM2-500M-Video-Instruct`` is one: ``config.json`` (a 1-layer, 32-wide
  SigLIP tower on 64² images, 16-pixel patches, a 2-layer, 64-wide Llama text model),
  the processor's files and a tokenizer made here (:func:`smolvlm_tokenizer`).
  ``SmolVLAConfig.vlm_model_name`` and the pre-processor's ``tokenizer_name`` are that folder's
  absolute path, so ``AutoConfig`` / ``AutoProcessor`` / ``AutoTokenizer`` read it with no hub;
  ``load_vlm_weights=False`` (the VLM's weights are in ``model.safetensors`` with the rest).
  Everything else is LeRobot's: SmolVLA's fields (``num_vlm_layers=2``, images padded to 64²)
  are ordinary config fields.
- **pi05**: LeRobot builds pi0.5 at fixed sizes (3.5 B parameters) on a fork of transformers
  that PyPI does not have; :mod:`crt_bridge.vla.pi05_sizes` says what ``pi05_sizes.json`` (in
  ``OUT``) changes while LeRobot's code builds it (VLM 64 wide, expert 32 wide, 2 layers each,
  8 heads of 16, a 1-layer SigLIP on 64² images). ``OUT/tokenizer/`` is a PaliGemma-style
  tokenizer made here (``<bos>`` first, the prompt ``Task: ..., State: 0..255 ...;\\nAction:``
  that pi0.5's processor writes), named by the pre-processor's ``tokenizer_name`` in place of
  ``google/paligemma-3b-pt-224``.

Both paths are absolute: a directory moved elsewhere is made again there.
Random weights: the action is well-formed, not useful. The real weights stay on the hub
(``lerobot/smolvla_base``, ``lerobot/pi05_base``, ``lerobot/pi05_libero``).
"""

from __future__ import annotations

import argparse
import os
import sys
from contextlib import contextmanager
from pathlib import Path

from crt_bridge.vla.pi05_sizes import GemmaSize, Pi05Sizes, VisionSize, pi05_sizes

KINDS = ("smolvla", "pi05")
VLM_DIR = "vlm"  # smolvla: the SmolVLM config, processor and tokenizer
TOKENIZER_DIR = "tokenizer"  # pi05: the PaliGemma-style tokenizer
IMAGE_SIDE = 64  # what both models see (each pads and resizes the camera image to it)

# Words of the Meta-World MT50 task names and the LIBERO-10 instructions, and what the policies'
# processors add; anything else is <unk>. A word tokenizer is all a random-weight model needs: it
# must give ids, masks and the special tokens the model code looks up.
WORDS = """
a and alphabet assembly back basket basketball bin black book bottom bowl box button butter
caddy cheese chocolate close coffee cream cup dial disassemble door down drawer faucet from
frying gripper hammer hand handle hang insert it its kettle ketchup left level lever lift lock
microwave moka mug of off on open opening peg pick place plate pot press pudding
pull push put reach right sauce shelf side slide soup stick stove sweep the tomato top topdown
tray turn two unlock unplug wall white window wrench yellow into both task state action hole out
picking soccer cabinet compartment in pots to up
""".split()
PUNCTUATION = list(",.:;!?-_'()")


def _word_vocab(special: list[str], extra: list[str] = ()) -> dict[str, int]:
    tokens = list(dict.fromkeys([*special, *(w.lower() for w in WORDS), *(w.capitalize() for w in WORDS),
                                 *PUNCTUATION, *extra]))
    return {token: index for index, token in enumerate(tokens)}


def _fast_tokenizer(vocab: dict[str, int], bos: str | None, **special):
    from tokenizers import Tokenizer, models, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token=special["unk_token"]))
    core.pre_tokenizer = pre_tokenizers.Whitespace()
    if bos is not None:
        core.post_processor = processors.TemplateProcessing(single=f"{bos} $A", pair=f"{bos} $A $B",
                                                            special_tokens=[(bos, vocab[bos])])
    return PreTrainedTokenizerFast(tokenizer_object=core, **special)


def smolvlm_tokenizer():
    """SmolVLM's special tokens (the image ones SmolVLA reads as ``fake_image_token_id`` /
    ``global_image_token_id``) over the word vocabulary."""
    image_tokens = {"image_token": "<image>", "fake_image_token": "<fake_token_around_image>",
                    "global_image_token": "<global-img>", "end_of_utterance_token": "<end_of_utterance>",
                    "video_token": "<video>"}
    vocab = _word_vocab(["<|endoftext|>", "<unk>", "<|im_start|>", *image_tokens.values()])
    return _fast_tokenizer(vocab, None, pad_token="<|endoftext|>", unk_token="<unk>", bos_token="<|im_start|>",
                           eos_token="<end_of_utterance>", extra_special_tokens=image_tokens)


def paligemma_tokenizer():
    """PaliGemma's layout (``<pad>`` 0, ``<eos>`` 1, ``<bos>`` 2 put first, ``<unk>`` 3) over the word
    vocabulary and the 256 state bins pi0.5 writes as numbers."""
    vocab = _word_vocab(["<pad>", "<eos>", "<bos>", "<unk>"], [str(i) for i in range(256)])
    return _fast_tokenizer(vocab, "<bos>", pad_token="<pad>", eos_token="<eos>", bos_token="<bos>",
                           unk_token="<unk>")


def _features(camera: str, size: int, state_dim: int, action_dim: int):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.utils.constants import ACTION, OBS_STATE

    inputs = {f"observation.images.{camera}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
              OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))}
    return inputs, {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))}


def _stats(state_dim: int, action_dim: int) -> dict:
    """Unit statistics for every normalisation mode the two policies use (MEAN_STD, QUANTILES)."""
    import torch
    from lerobot.utils.constants import ACTION, OBS_STATE

    def unit(dim: int) -> dict:
        return {"mean": torch.zeros(dim), "std": torch.ones(dim), "min": -torch.ones(dim), "max": torch.ones(dim),
                "q01": -torch.ones(dim), "q99": torch.ones(dim)}

    return {OBS_STATE: unit(state_dim), ACTION: unit(action_dim)}


def _save(policy, preprocessor, postprocessor, out: Path) -> None:
    policy.save_pretrained(out)
    preprocessor.save_pretrained(out)
    postprocessor.save_pretrained(out)


def write_smolvla(out: Path, *, camera: str = "corner2", size: int = 120, state_dim: int = 4, action_dim: int = 4,
                  seed: int = 0) -> Path:
    """A random SmolVLA (LeRobot's ``SmolVLAPolicy``) over a tiny SmolVLM made in ``out/vlm``."""
    import torch
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor
    from transformers.models.smolvlm.video_processing_smolvlm import SmolVLMVideoProcessor

    out = Path(out).resolve()
    vlm = out / VLM_DIR
    vlm.mkdir(parents=True, exist_ok=True)
    tokenizer = smolvlm_tokenizer()
    side = {"longest_edge": IMAGE_SIDE}
    image_processor = SmolVLMImageProcessor(do_image_splitting=False, size=side, max_image_size=side)
    # image_seq_len: (64 / 16)² patches pixel-shuffled by scale_factor 2 -> 4 tokens per image.
    SmolVLMProcessor(image_processor=image_processor, tokenizer=tokenizer, video_processor=SmolVLMVideoProcessor(),
                     image_seq_len=4).save_pretrained(vlm)
    SmolVLMConfig(
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"), pad_token_id=tokenizer.pad_token_id, scale_factor=2,
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                       "image_size": IMAGE_SIDE, "patch_size": 16},
        text_config={"model_type": "llama", "vocab_size": len(tokenizer), "hidden_size": 64, "intermediate_size": 128,
                     "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 16,
                     "max_position_embeddings": 512, "pad_token_id": tokenizer.pad_token_id},
    ).save_pretrained(vlm)
    inputs, outputs = _features(camera, size, state_dim, action_dim)
    config = SmolVLAConfig(vlm_model_name=str(vlm), load_vlm_weights=False, num_vlm_layers=2,
                           resize_imgs_with_padding=(IMAGE_SIDE, IMAGE_SIDE), device="cpu", push_to_hub=False,
                           input_features=inputs, output_features=outputs)
    torch.manual_seed(seed)
    with _quiet():
        policy = SmolVLAPolicy(config)
    _save(policy, *make_smolvla_pre_post_processors(config, _stats(state_dim, action_dim)), out)
    return out


TINY_PI05 = Pi05Sizes(
    # The config keeps LeRobot's variant names (paligemma_variant="gemma_2b",
    # action_expert_variant="gemma_300m"); in this directory they mean these sizes.
    variants={"gemma_2b": GemmaSize(width=64, depth=2, mlp_dim=128, head_dim=16),
              "gemma_300m": GemmaSize(width=32, depth=2, mlp_dim=64, head_dim=16)},
    vocab_size=0,  # the tokenizer's, filled in at writing
    vision=VisionSize(),
)


def write_pi05(out: Path, *, camera: str = "corner2", size: int = 120, state_dim: int = 4, action_dim: int = 4,
               seed: int = 0) -> Path:
    """A random pi0.5 (LeRobot's ``PI05Policy``) at :data:`TINY_PI05`'s sizes, tokenizer in ``out/tokenizer``."""
    import torch
    from lerobot.policies.pi05 import processor_pi05
    from lerobot.policies.pi05.configuration_pi05 import PI05Config
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    out = Path(out).resolve()
    tokenizer_dir = out / TOKENIZER_DIR
    tokenizer_dir.mkdir(parents=True, exist_ok=True)
    tokenizer = paligemma_tokenizer()
    tokenizer.save_pretrained(tokenizer_dir)
    sizes = Pi05Sizes(variants=TINY_PI05.variants, vocab_size=len(tokenizer), vision=TINY_PI05.vision)
    inputs, outputs = _features(camera, size, state_dim, action_dim)
    # tokenizer_max_length: "Task: <≤ 8 words>, State: <32 bins>;\nAction:" is < 64 tokens here.
    config = PI05Config(image_resolution=(IMAGE_SIDE, IMAGE_SIDE), tokenizer_max_length=64, device="cpu",
                        push_to_hub=False, input_features=inputs, output_features=outputs)
    torch.manual_seed(seed)
    with pi05_sizes(sizes, config.paligemma_variant, config.action_expert_variant), _quiet():
        policy = PI05Policy(config)
    # LeRobot's own pipeline, its one hub name (the PaliGemma tokenizer) pointed at ours.
    with _tokenizer_named(processor_pi05, str(tokenizer_dir)):
        processors = processor_pi05.make_pi05_pre_post_processors(config, _stats(state_dim, action_dim))
    _save(policy, *processors, out)
    sizes.write(out)
    return out


@contextmanager
def _tokenizer_named(module, name: str):
    """``module.TokenizerProcessorStep`` built with ``tokenizer_name=name`` whatever it is asked."""
    original = module.TokenizerProcessorStep
    module.TokenizerProcessorStep = lambda **kwargs: original(**{**kwargs, "tokenizer_name": name})
    try:
        yield
    finally:
        module.TokenizerProcessorStep = original


@contextmanager
def _quiet():
    """LeRobot's model constructors print progress to stdout; the CLI keeps stdout for the path."""
    saved = sys.stdout
    sys.stdout = sys.stderr
    try:
        yield
    finally:
        sys.stdout = saved


WRITERS = {"smolvla": write_smolvla, "pi05": write_pi05}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-tiny", description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=KINDS)
    p.add_argument("out", type=Path, help="the policy directory to write (crt-vla --policy.path OUT)")
    p.add_argument("--camera", default="corner2", help="the image feature's camera (observation.images.CAMERA)")
    p.add_argument("--size", type=int, default=120, help="the image feature's side (crt-vla resizes frames to it)")
    p.add_argument("--state-dim", type=int, default=4, help="observation.state width (Meta-World: 4)")
    p.add_argument("--action-dim", type=int, default=4, help="action width (Meta-World: 4)")
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    out = WRITERS[args.kind](args.out, camera=args.camera, size=args.size, state_dim=args.state_dim,
                             action_dim=args.action_dim, seed=args.seed)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
