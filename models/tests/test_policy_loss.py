"""The policy loss: the frozen policy's action on the restored frame against the clean frame's,
batched, through the policy's own processors, differentiable in the image."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import data_args
from crt_models.config import TrainError
from crt_models.data import PairedCrops, read_pairs
from crt_models.fidelity import PolicyProbe
from crt_models.policy_loss import PolicyLoss
from crt_models.train import train


@pytest.fixture(scope="module")
def policy_and_sets(make_paired_sets, tmp_path_factory):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    policy = tmp_path_factory.mktemp("policy") / "policy"
    random_checkpoint(policy, camera="corner2", size=32, seed=0)
    sets = make_paired_sets(["gaussian-noise:0.5"], episodes=5, steps=8, size=32, task="metaworld/reach-v3",
                            camera="corner2", state_dim=39)
    return str(policy), sets


def _batch(sets, n=6):
    pairs = read_pairs(sets[0])[:n]
    items = PairedCrops(pairs, ["gaussian-noise:0.5"], None)
    corrupted = torch.stack([items[i][0] for i in range(n)])
    clean = torch.stack([items[i][1] for i in range(n)])
    return pairs, corrupted, clean


def test_batched_actions_are_the_probe_s_one_frame_actions(policy_and_sets):
    path, sets = policy_and_sets
    probe = PolicyProbe(path)
    loss = PolicyLoss(probe)
    pairs, corrupted, _ = _batch(sets)
    batched = loss.actions(corrupted, pairs).detach().numpy()
    for row, pair, image in zip(batched, pairs, corrupted, strict=True):
        pixels = (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        np.testing.assert_allclose(row, probe.action(pair, pixels), atol=1e-5)


def test_the_loss_is_zero_on_the_clean_frame_and_its_gradient_reaches_the_image(policy_and_sets):
    path, sets = policy_and_sets
    loss = PolicyLoss(PolicyProbe(path))
    pairs, corrupted, clean = _batch(sets)
    assert loss(clean, clean, pairs).item() == pytest.approx(0.0, abs=1e-7)
    image = corrupted.clone().requires_grad_(True)
    value = loss(image, clean, pairs)
    assert value.item() > 0
    value.backward()
    assert image.grad is not None and image.grad.abs().sum() > 0
    assert all(p.grad is None for p in loss.loaded.policy.parameters()), "the policy is frozen"


def test_crt_train_adds_the_policy_loss_on_whole_frames_only(policy_and_sets, tmp_path):
    path, sets = policy_and_sets
    common = ["--preset", "tiny", *data_args(sets), "--amp", "none", "--quiet", "--batch-size", "4",
              "--lr", "3e-3", "--policy", path]
    result = train([*common, "--out", str(tmp_path / "run"), "--crop", "0", "--epochs", "2",
                    "--lambda-policy", "1"])
    policy = [h["policy"] for h in result["history"]]
    assert policy and all(np.isfinite(policy))
    with pytest.raises(TrainError, match="whole frames"):
        train([*common, "--out", str(tmp_path / "cropped"), "--crop", "16", "--lambda-policy", "1"])
    with pytest.raises(TrainError, match="needs --policy"):
        train(["--preset", "tiny", *data_args(sets), "--out", str(tmp_path / "x"), "--crop", "0",
               "--lambda-policy", "1"])
