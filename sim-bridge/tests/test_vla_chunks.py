"""Action chunks in ``crt_pixel_mt``: the target rows of each sample's next K actions stop at its
episode's end and flag the padding; the padded steps do not count in the loss; ``select_action``
plays ``n_action_steps`` of one chunk and then looks again, and ``reset`` forgets the rest; a
chunked run of ``crt-vla-train`` saves a checkpoint that reloads through crt-vla's path and acts,
and resuming it with another chunk is refused."""

import json

import numpy as np
import pytest
import torch

from crt_bridge.bus.frames import build_frame
from crt_bridge.vla import train
from crt_bridge.vla.pixel_mt_policy import CrtPixelMtPolicy, TemporalEnsemble, chunk_errors, default_config
from crt_bridge.vla.policy import Actor, load_policy

SIZE = 32

pytestmark = pytest.mark.usefixtures("lerobot_offline")


def test_chunk_rows_stop_at_the_episode_end_and_flag_the_padding():
    rows, pads = train.chunk_rows(np.array([7, 7, 7, 2, 2]), 3)
    np.testing.assert_array_equal(rows, [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]])
    np.testing.assert_array_equal(pads, [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 0, 1], [0, 1, 1]])
    with pytest.raises(ValueError, match="consecutive"):
        train.chunk_rows(np.array([0, 1, 0]), 2)


def test_padded_steps_do_not_count_in_the_loss():
    pred = torch.zeros(2, 3, 4)
    target = torch.ones(2, 3, 4)
    is_pad = torch.tensor([[False, False, True], [False, True, True]])
    np.testing.assert_allclose(chunk_errors(pred, target, is_pad).numpy(), [1.0, 1.0])
    target[0, 2] = 100.0  # a padded step's value changes nothing
    target[1, 1:] = -50.0
    np.testing.assert_allclose(chunk_errors(pred, target, is_pad).numpy(), [1.0, 1.0])
    target[0, 1] = 3.0  # a real one does
    assert float(chunk_errors(pred, target, is_pad)[0]) == pytest.approx((1 + 9) / 2)


def chunked_policy(chunk: int, steps: int) -> CrtPixelMtPolicy:
    torch.manual_seed(0)
    return CrtPixelMtPolicy(default_config("corner2", SIZE, ["reach"], chunk_size=chunk, n_action_steps=steps))


def observation(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"observation.images.corner2": torch.from_numpy(rng.random((1, 3, SIZE, SIZE), dtype=np.float32)),
            "observation.state": torch.from_numpy(rng.normal(size=(1, 4)).astype(np.float32)), "task": ["reach"]}


def test_select_action_plays_n_steps_of_a_chunk_then_looks_again():
    policy = chunked_policy(chunk=5, steps=3)
    first = observation(0)
    chunk = policy.predict_action_chunk(first)
    assert chunk.shape == (1, 5, 4)
    played = [policy.select_action(first if i == 0 else observation(i)) for i in range(3)]
    for i in range(3):  # the later frames were not looked at: the first chunk's actions, in order
        torch.testing.assert_close(played[i], chunk[:, i])
    fourth = observation(3)
    torch.testing.assert_close(policy.select_action(fourth), policy.predict_action_chunk(fourth)[:, 0])
    policy.reset()  # a new episode: the rest of the chunk is dropped
    torch.testing.assert_close(policy.select_action(first), chunk[:, 0])


def test_the_temporal_ensemble_plays_each_steps_weighted_mean_of_every_chunks_prediction():
    """Step t's action is the mean of the chunks issued at t-K+1..t, each at its offset, weighted
    exp(-coeff * rank) with the oldest ranked 0 (written out here the long way)."""
    k, coeff = 3, 0.5
    chunks = [torch.randn(2, k, 4, generator=torch.Generator().manual_seed(t)) for t in range(6)]
    ensemble = TemporalEnsemble(coeff)
    for t, chunk in enumerate(chunks):
        issued = list(range(max(0, t - k + 1), t + 1))  # oldest first
        weights = [np.exp(-coeff * rank) for rank in range(len(issued))]
        expected = sum(w * chunks[i][:, t - i] for w, i in zip(weights, issued, strict=True)) / sum(weights)
        torch.testing.assert_close(ensemble.play(chunk), expected)
    ensemble.reset()  # a new episode: nothing of the old chunks is left
    torch.testing.assert_close(ensemble.play(chunks[0]), chunks[0][:, 0])


def test_a_policy_with_a_temporal_ensemble_looks_every_step_and_forgets_on_reset():
    torch.manual_seed(0)
    policy = CrtPixelMtPolicy(default_config("corner2", SIZE, ["reach"], chunk_size=4, n_action_steps=1,
                                             temporal_ensemble_coeff=0.01))
    frames = [observation(i) for i in range(3)]
    chunks = [policy.predict_action_chunk(frame) for frame in frames]
    played = [policy.select_action(frame) for frame in frames]
    torch.testing.assert_close(played[0], chunks[0][:, 0])
    w = np.exp(-0.01)
    torch.testing.assert_close(played[1], (chunks[0][:, 1] + w * chunks[1][:, 0]) / (1 + w))
    policy.reset()
    torch.testing.assert_close(policy.select_action(frames[2]), chunks[2][:, 0])


def test_bad_chunk_settings_are_refused():
    with pytest.raises(ValueError, match="temporal ensemble"):
        default_config("corner2", SIZE, ["reach"], chunk_size=4, n_action_steps=2, temporal_ensemble_coeff=0.01)
    with pytest.raises(ValueError, match="n_action_steps"):
        default_config("corner2", SIZE, ["reach"], chunk_size=2, n_action_steps=3)
    with pytest.raises(ValueError, match="n_action_steps"):
        default_config("corner2", SIZE, ["reach"], chunk_size=4, n_action_steps=0)


def test_a_chunked_run_trains_saves_reloads_and_acts(tmp_path, tiny_demos, capsys):
    common = [str(tiny_demos), "--epochs", "2", "--batch-size", "8", "--threads", "1", "--channels", "8", "16",
              "16", "16", "--out", str(tmp_path / "run")]
    assert train.main([*common, "--chunk-size", "4", "--n-action-steps", "2", "--time-budget-min", "1e-9"]) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert (config["chunk_size"], config["n_action_steps"]) == (4, 2)
    summary = json.loads((tmp_path / "run" / "training.json").read_text())
    assert summary["settings"]["chunk_size"] == "4"
    row = json.loads((tmp_path / "run" / "train.jsonl").read_text())
    assert row["val_loss"] > 0

    # Resuming with another chunk is refused, saying which setting differs.
    assert train.main([*common, "--chunk-size", "3", "--resume"]) == 2
    assert "chunk_size" in capsys.readouterr().err
    assert train.main([*common, "--chunk-size", "4", "--n-action-steps", "2", "--resume"]) == 0

    loaded = load_policy(str(tmp_path / "run"))
    assert loaded.policy.config.chunk_size == 4
    actor = Actor(loaded)
    rng = np.random.default_rng(0)
    frame = build_frame(task="metaworld/push-v3", instruction="push", episode=0, step=0, seed=0,
                        images={"corner2": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)},
                        state=rng.normal(size=39).astype(np.float32))
    action = actor.act(frame)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)


def test_a_bad_n_action_steps_is_a_clear_error(tmp_path, tiny_demos, capsys):
    assert train.main([str(tiny_demos), "--out", str(tmp_path / "run"), "--chunk-size", "2",
                       "--n-action-steps", "5"]) == 2
    assert "--n-action-steps" in capsys.readouterr().err
