"""The augmentation twin's data (``crt_bridge.vla.augment``, ``crt-vla-train --corrupt-share``): every
training frame has a corrupted copy made by the Rust engine exactly as corrupt-node would corrupt that
frame on the bus (same seed, episode, step, camera: the bytes of ``crt-corrupt`` single-file mode);
each task's episodes go round the paper's five; the copy is kept and reused, and refused when it was
made from something else; a twin run stopped and resumed ends with the bytes of one that never
stopped, and differs from the clean policy trained on the same data."""

import json
import subprocess

import numpy as np
import pytest
from PIL import Image

from crt_bridge.binaries import rust_binary
from crt_bridge.vla import augment, train

SIZE = 16


pytestmark = pytest.mark.usefixtures("lerobot_offline")


def synthetic_frames(episodes_per_task: int = 6, steps: int = 3) -> augment.Frames:
    rng = np.random.default_rng(3)
    n = 2 * episodes_per_task * steps
    return augment.Frames(images=rng.integers(0, 256, (n, 3, SIZE, SIZE), dtype=np.uint8),
                          episodes=np.repeat(np.arange(2 * episodes_per_task), steps),
                          task_ids=np.repeat([0, 1], episodes_per_task * steps), camera="corner2")


def corrupt_one(tmp_path, image_chw: np.ndarray, *, spec: str, seed: int, episode: int, step: int) -> np.ndarray:
    """crt-corrupt's single-file mode: the bytes corrupt-node produces for this frame."""
    source, target = tmp_path / "one.png", tmp_path / "one-out.png"
    Image.fromarray(np.ascontiguousarray(image_chw.transpose(1, 2, 0))).save(source)
    subprocess.run([str(rust_binary("crt-corrupt", profile="release")), "--corruption", spec, "--seed", str(seed),
                    "--episode", str(episode), "--step", str(step), "--camera", "corner2", str(source), str(target)],
                   check=True, capture_output=True)
    return np.asarray(Image.open(target).convert("RGB")).transpose(2, 0, 1)


def test_each_frame_is_corrupted_as_corrupt_node_would_and_the_copy_is_kept(tmp_path, monkeypatch):
    frames = synthetic_frames()
    copy = augment.corrupted_copy(frames, tmp_path / "augment", seed=7)
    assert copy.shape == frames.images.shape and copy.dtype == np.uint8

    assigned = augment.corruption_of_episodes(frames, augment.PAPER_CORRUPTIONS)
    # Each task's six episodes: the five, then the first again.
    assert [assigned[e] for e in range(6)] == [*augment.PAPER_CORRUPTIONS, augment.PAPER_CORRUPTIONS[0]]
    assert [assigned[e] for e in range(6, 12)] == [assigned[e] for e in range(6)]
    steps = augment.steps_within_episodes(frames.episodes)
    assert steps.tolist()[:7] == [0, 1, 2, 0, 1, 2, 0]
    for index in (0, 4, 8, 14, 20, 35):  # every corruption, both tasks, first and later steps
        episode, step = int(frames.episodes[index]), int(steps[index])
        expected = corrupt_one(tmp_path, frames.images[index], spec=assigned[episode], seed=7, episode=episode,
                               step=step)
        np.testing.assert_array_equal(copy[index], expected, err_msg=f"frame {index} ({assigned[episode]})")
    assert not np.array_equal(copy, frames.images)
    record = json.loads((tmp_path / "augment" / "corrupted.json").read_text())
    assert record["seed"] == 7 and record["episodes_per_corruption"]["centered-square"] == 4

    # Kept: read back, not made again.
    monkeypatch.setattr(augment, "_make", lambda *a, **k: pytest.fail("the kept copy was made again"))
    np.testing.assert_array_equal(augment.corrupted_copy(frames, tmp_path / "augment", seed=7), copy)
    with pytest.raises(augment.StaleCopy, match="seed"):
        augment.corrupted_copy(frames, tmp_path / "augment", seed=8)
    other = augment.Frames(frames.images[::-1].copy(), frames.episodes, frames.task_ids, frames.camera)
    with pytest.raises(augment.StaleCopy, match="frames_sha256"):
        augment.corrupted_copy(other, tmp_path / "augment", seed=7)


def test_mixing_draws_from_seed_epoch_and_step_alone():
    clean = np.zeros((10, 3, 2, 2), dtype=np.uint8)
    corrupted = np.full_like(clean, 255)
    idx = np.arange(10)
    first = augment.mix(clean, corrupted, idx, share=0.5, seed=1, epoch=2, step=3)
    np.testing.assert_array_equal(first, augment.mix(clean, corrupted, idx, share=0.5, seed=1, epoch=2, step=3))
    assert 0 < (first[:, 0, 0, 0] == 255).sum() < 10
    assert not np.array_equal(first, augment.mix(clean, corrupted, idx, share=0.5, seed=1, epoch=2, step=4))
    assert (augment.mix(clean, corrupted, idx, share=1.0, seed=1, epoch=0, step=0) == 255).all()
    assert clean.max() == 0  # the clean frames are never written


def test_the_twin_trains_resumes_to_the_same_bytes_and_differs_from_the_clean_policy(tmp_path, tiny_demos, capsys):
    data = tiny_demos
    common = [str(data), "--epochs", "2", "--batch-size", "8", "--threads", "1", "--channels", "8", "16", "16", "16",
              "--corrupt-share", "0.5", "--corruption-seed", "3"]
    assert train.main([*common, "--out", str(tmp_path / "twin")]) == 0
    assert train.main([*common, "--out", str(tmp_path / "resumed"), "--time-budget-min", "1e-9"]) == 0
    assert train.main([*common, "--out", str(tmp_path / "resumed"), "--resume"]) == 0
    assert train.main([*common[:-4], "--out", str(tmp_path / "clean")]) == 0
    weights = {name: (tmp_path / name / "model.safetensors").read_bytes() for name in ("twin", "resumed", "clean")}
    assert weights["twin"] == weights["resumed"]
    assert weights["twin"] != weights["clean"]
    settings = json.loads((tmp_path / "twin" / "training.json").read_text())["settings"]
    assert settings["corrupt_share"] == "0.5" and settings["corruption_seed"] == "3"
    assert (tmp_path / "twin" / "augment" / "corrupted.npy").is_file()

    # Resuming the twin as a clean run is refused; so is a share outside (0, 1].
    capsys.readouterr()
    assert train.main([*common[:-4], "--out", str(tmp_path / "resumed"), "--resume"]) == 2
    assert "corrupt_share" in capsys.readouterr().err
    assert train.main([*common[:-4], "--corrupt-share", "1.5", "--out", str(tmp_path / "bad")]) == 2
