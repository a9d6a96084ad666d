"""crt-vla-tiny's parts on their own: the tokenizers made here carry what SmolVLA's and pi0.5's code
look up, ``pi05_sizes.json`` round-trips and refuses sizes pi0.5 cannot run, and the stand-in for
LeRobot's transformers fork (:mod:`crt_bridge.vla.pi05_sizes`) computes, through pi0.5's inference
path (prefix once into a cache, then denoising steps that only read it), exactly what LeRobot's own
training forward computes over prefix and suffix together. (The bus end to end:
``tests/test_vla_tiny_configs.py``.)"""

import pytest
import torch

from crt_bridge.vla.pi05_sizes import GemmaSize, Pi05Sizes, VisionSize, pi05_sizes
from crt_bridge.vla.tiny_vla import TINY_PI05, paligemma_tokenizer, smolvlm_tokenizer


def test_smolvlm_tokenizer_has_the_image_tokens_smolvla_reads():
    tokenizer = smolvlm_tokenizer()
    ids = {tokenizer.convert_tokens_to_ids(t) for t in ("<image>", "<fake_token_around_image>", "<global-img>")}
    assert {tokenizer.fake_image_token_id, tokenizer.global_image_token_id} <= ids
    assert tokenizer.unk_token_id not in ids and len(ids) == 3
    encoded = tokenizer("Press the button top down\n")["input_ids"]
    assert tokenizer.unk_token_id not in encoded and len(encoded) == 5


def test_paligemma_tokenizer_puts_bos_first_and_knows_a_pi05_prompt():
    tokenizer = paligemma_tokenizer()
    assert (tokenizer.pad_token_id, tokenizer.eos_token_id, tokenizer.bos_token_id) == (0, 1, 2)
    # What Pi05PrepareStateTokenizerProcessorStep writes: words, punctuation, state bins 0..255.
    prompt = "Task: pick and place the mug, State: 0 17 128 255;\nAction: "
    encoded = tokenizer(prompt, padding="max_length", max_length=32)
    ids = encoded["input_ids"]
    assert ids[0] == tokenizer.bos_token_id and tokenizer.unk_token_id not in ids
    # <bos> Task : pick and place the mug , State : 0 17 128 255 ; Action :
    assert sum(encoded["attention_mask"]) == 18 and ids[18:] == [tokenizer.pad_token_id] * 14


def test_every_meta_world_instruction_is_in_both_vocabularies():
    from crt_bridge.sim.metaworld import instruction_for, mt50_tasks

    for tokenizer in (smolvlm_tokenizer(), paligemma_tokenizer()):
        ids = {task: tokenizer(instruction_for(task))["input_ids"] for task in mt50_tasks()}
        assert not [task for task, encoded in ids.items() if tokenizer.unk_token_id in encoded]


def test_sizes_file_round_trips_and_refuses_what_pi05_cannot_run(tmp_path):
    TINY_PI05.write(tmp_path)
    assert Pi05Sizes.read(tmp_path) == TINY_PI05
    TINY_PI05.check("gemma_2b", "gemma_300m")
    with pytest.raises(ValueError, match="no size for variant"):
        TINY_PI05.check("gemma_2b", "gemma_7b")
    with pytest.raises(ValueError, match="different variants"):
        TINY_PI05.check("gemma_2b", "gemma_2b")
    shallow = Pi05Sizes({"a": GemmaSize(64, 2, 128, 16), "b": GemmaSize(32, 3, 64, 16)}, 10, VisionSize())
    with pytest.raises(ValueError, match="same depth and head_dim"):
        shallow.check("a", "b")


def test_pi05_at_tiny_sizes_caches_its_prefix_as_lerobots_joint_forward_attends():
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.pi05.configuration_pi05 import PI05Config
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy, make_att_2d_masks

    inputs = {"observation.images.c": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(4,))}
    config = PI05Config(image_resolution=(64, 64), chunk_size=10, n_action_steps=10, device="cpu", push_to_hub=False,
                        input_features=inputs,
                        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(4,))})
    sizes = Pi05Sizes(TINY_PI05.variants, vocab_size=50, vision=TINY_PI05.vision)
    torch.manual_seed(0)
    with pi05_sizes(sizes, config.paligemma_variant, config.action_expert_variant):
        model = PI05Policy(config).model.eval()
    for name, parameter in model.named_parameters():
        if "dense.weight" in name:  # zero-initialised: make the time condition matter
            torch.nn.init.normal_(parameter, std=0.05)
    images, image_masks = [torch.rand(2, 3, 64, 64) * 2 - 1], [torch.ones(2, dtype=torch.bool)]
    tokens, masks = torch.randint(0, 50, (2, 12)), torch.ones(2, 12, dtype=torch.bool)
    masks[1, 9:] = False  # a padded prompt
    actions, noise, time = torch.randn(2, 10, 32), torch.randn(2, 10, 32), torch.tensor([0.3, 0.8])
    with torch.no_grad():
        # LeRobot's training forward: prefix and suffix through every layer together.
        joint = model.forward(images, image_masks, tokens, masks, actions, noise=noise, time=time)
        # Its inference path: the prefix once, into a cache; denoising steps read it (twice: unchanged).
        embeddings, pad_masks, att_masks = model.embed_prefix(images, image_masks, tokens, masks)
        _, cache = model.paligemma_with_expert.forward(
            attention_mask=model._prepare_attention_masks_4d(make_att_2d_masks(pad_masks, att_masks)),
            position_ids=torch.cumsum(pad_masks, dim=1) - 1, past_key_values=None, inputs_embeds=[embeddings, None],
            use_cache=True)
        x_t = time[:, None, None] * noise + (1 - time[:, None, None]) * actions
        for _ in range(2):
            velocity = model.denoise_step(pad_masks, cache, x_t, time)
            cached = torch.nn.functional.mse_loss(noise - actions, velocity, reduction="none")
            torch.testing.assert_close(cached, joint, rtol=1e-5, atol=1e-6)
        # The time condition (adaRMS) reaches the output.
        other = torch.nn.functional.mse_loss(noise - actions, model.denoise_step(pad_masks, cache, x_t, time / 2),
                                             reduction="none")
        assert (other - joint).abs().max() > 1e-2
