"""``crt_pixel_mt``: one checkpoint for many tasks, conditioned on the instruction. A saved policy
reloads through LeRobot's loading path (crt-vla's) and acts exactly as before it was saved; another
instruction gives another action for the same frame; an instruction it was not trained on is an
error, never a default; ``crt-vla-train`` trains it from a LeRobotDataset with held-out episodes, and
a run stopped and resumed ends with the same weights as one that never stopped. The single-task
``crt_pixel`` still trains from npz folders."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crt_bridge.bus.frames import build_frame
from crt_bridge.vla import train
from crt_bridge.vla.features import FeatureMappingError
from crt_bridge.vla.pixel_mt_policy import (
    CrtPixelMtPolicy,
    UnknownInstruction,
    default_config,
    make_crt_pixel_mt_pre_post_processors,
)
from crt_bridge.vla.pixel_policy import save_checkpoint
from crt_bridge.vla.policy import Actor, load_policy

SIZE = 32
INSTRUCTIONS = ["reach", "drawer close", "push"]
REPO = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("lerobot_offline")


def frame(instruction: str, step: int = 0, seed: int = 0):
    rng = np.random.default_rng(seed)
    return build_frame(task="metaworld/reach-v3", instruction=instruction, episode=0, step=step, seed=0,
                       images={"corner2": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)},
                       state=rng.normal(size=39).astype(np.float32))


def in_memory_action(policy, preprocessor, postprocessor, wire_frame) -> np.ndarray:
    """The action of the policy object itself, before any save: the same pipeline crt-vla runs."""
    from crt_bridge.bus.frames import frame_images
    from crt_bridge.vla.features import FeatureMap

    features = FeatureMap({"observation.images.corner2": (3, SIZE, SIZE)}, 4)
    observation = features.observation(wire_frame.task, frame_images(wire_frame), list(wire_frame.state),
                                       wire_frame.instruction)
    observation = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in observation.items()}
    with torch.inference_mode():
        return postprocessor(policy.select_action(preprocessor(observation))).numpy().reshape(-1)


def test_a_saved_policy_reloads_and_acts_identically_and_listens_to_the_instruction(tmp_path):
    torch.manual_seed(5)
    config = default_config("corner2", SIZE, INSTRUCTIONS)
    assert config.instructions == ("drawer close", "push", "reach")  # sorted: the vocabulary
    policy = CrtPixelMtPolicy(config)
    with torch.no_grad():  # FiLM starts as the identity; give it weights so its save/load is tested too
        for film in policy.net.films:
            film.weight.normal_(0, 0.3)
    stats = {"observation.state": {"mean": torch.tensor([0.1, 0.6, 0.2, 0.5]),
                                   "std": torch.tensor([0.2, 0.1, 0.1, 0.3])},
             "action": {"mean": torch.zeros(4), "std": torch.ones(4)}}
    pre, post = make_crt_pixel_mt_pre_post_processors(config, stats)
    policy.eval()
    before = {instruction: in_memory_action(policy, pre, post, frame(instruction)) for instruction in INSTRUCTIONS}

    save_checkpoint(policy, pre, post, tmp_path / "policy")
    files = {p.name for p in (tmp_path / "policy").iterdir()}
    assert {"config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"} <= files
    assert not [name for name in files if name.endswith((".pkl", ".pt", ".bin"))]
    loaded = load_policy(str(tmp_path / "policy"))
    assert loaded.type == "crt_pixel_mt" and type(loaded.policy) is CrtPixelMtPolicy
    assert loaded.feature_map.instructions == ("drawer close", "push", "reach")
    actor = Actor(loaded)
    for instruction in INSTRUCTIONS:
        np.testing.assert_array_equal(actor.act(frame(instruction)), before[instruction])
    # Same frame, other instruction: other action.
    assert min(float(np.abs(before[a] - before[b]).max()) for a in INSTRUCTIONS for b in INSTRUCTIONS if a != b) > 1e-3

    with pytest.raises(FeatureMappingError, match=r"knows the instructions .* says 'open the door'"):
        actor.act(frame("open the door"))
    with pytest.raises(UnknownInstruction, match="not trained on the instruction"):
        loaded.policy.select_action({"observation.images.corner2": torch.zeros(1, 3, SIZE, SIZE),
                                     "observation.state": torch.zeros(1, 4), "task": ["open the door"]})
    with pytest.raises(UnknownInstruction, match="needs the task's instruction"):
        loaded.policy.select_action({"observation.images.corner2": torch.zeros(1, 3, SIZE, SIZE),
                                     "observation.state": torch.zeros(1, 4)})
    with pytest.raises(ValueError, match="needs the instructions"):
        default_config("corner2", SIZE, [])


LIBERO_CAMERAS = ["agentview", "wrist"]


def libero_frame(images: dict[str, np.ndarray], seed: int = 0):
    return build_frame(task="libero_10/0", instruction="reach", episode=0, step=0, seed=0, images=images,
                       state=np.random.default_rng(seed).normal(size=9).astype(np.float32))


def test_a_two_camera_policy_acts_on_both_images_of_a_libero_frame(tmp_path):
    """LIBERO's policy reads agentview and wrist: after a save and a reload through crt-vla's path,
    changing either camera's image changes the action, so both reach the network; a frame without
    one of them is refused."""
    from crt_bridge.vla.pixel_mt_policy import random_checkpoint

    random_checkpoint(tmp_path / "policy", ["reach"], camera=LIBERO_CAMERAS, size=SIZE, seed=3, state_dim=8,
                      action_dim=7)
    loaded = load_policy(str(tmp_path / "policy"))
    assert list(loaded.policy.config.image_features) == [f"observation.images.{c}" for c in LIBERO_CAMERAS]
    actor = Actor(loaded)
    rng = np.random.default_rng(0)
    images = {camera: rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for camera in LIBERO_CAMERAS}
    action = actor.act(libero_frame(images))
    assert action.shape == (7,)
    for camera in LIBERO_CAMERAS:
        other = dict(images, **{camera: rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)})
        assert float(np.abs(actor.act(libero_frame(other)) - action).max()) > 1e-4, f"{camera} is not read"
    with pytest.raises(FeatureMappingError, match="wrist"):
        actor.act(libero_frame({"agentview": images["agentview"]}))


def test_the_committed_one_camera_checkpoints_load_weight_for_weight():
    """The network grew a camera count; a one-camera checkpoint's weights still fill it exactly (no
    key missing or left over: LeRobot's own loader is not strict)."""
    from safetensors.torch import load_file

    for name in ("metaworld-mt10near", "metaworld-mt10near-twin"):
        root = REPO / "sim-bridge" / "checkpoints" / name
        policy = load_policy(str(root)).policy
        assert type(policy) is CrtPixelMtPolicy
        policy.load_state_dict(load_file(str(root / "model.safetensors")), strict=True)  # raises on a mismatch


@pytest.mark.parametrize("name", ["libero10-3task", "libero10-3task-chunk10", "libero10-3task-chunk10-s2",
                                  "libero10-3task-chunk10-s2lag-te"])
def test_the_committed_libero_checkpoints_load_strict_and_act_on_both_cameras(name):
    """sim-bridge/checkpoints/libero10-3task*: every weight in place, both 128² cameras and the bus's
    state in (9 floats, the 8-d proprioception taken from them), a 7-d action out for each of its
    three instructions, the same action twice (a chunked policy starts a fresh chunk after a reset)."""
    from safetensors.torch import load_file

    root = REPO / "sim-bridge" / "checkpoints" / name
    loaded = load_policy(str(root))
    loaded.policy.load_state_dict(load_file(str(root / "model.safetensors")), strict=True)
    assert list(loaded.policy.config.image_features) == [f"observation.images.{c}" for c in LIBERO_CAMERAS]
    training = json.loads((root / "provenance" / "training.json").read_text())
    instructions = training["instructions"]
    assert len(instructions) == 3
    # The chunk the policy plays is the one it was trained with (a run without one: a chunk of one).
    chunk = int(training["settings"].get("chunk_size", 1))
    assert loaded.policy.config.chunk_size == chunk
    rng = np.random.default_rng(0)
    images = {camera: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8) for camera in LIBERO_CAMERAS}
    for instruction in instructions:
        frame = build_frame(task="libero_10/1", instruction=instruction, episode=0, step=0, seed=0, images=images,
                            state=np.random.default_rng(1).normal(size=9).astype(np.float32))
        first, again = Actor(loaded).act(frame), Actor(loaded).act(frame)
        assert first.shape == (7,) and np.isfinite(first).all()
        np.testing.assert_array_equal(first, again)


def test_lerobots_factory_finds_the_type_as_a_plugin():
    """What lerobot-train / lerobot-eval do with a third-party type: class and processors by name."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    assert get_policy_class("crt_pixel_mt") is CrtPixelMtPolicy
    pre, post = make_pre_post_processors(default_config("corner2", SIZE, INSTRUCTIONS))
    assert [type(step).__name__ for step in pre.steps][-1] == "NormalizerProcessorStep"


def test_train_from_a_lerobot_dataset_with_validation_and_resume(tmp_path, tiny_demos, capsys):
    data = tiny_demos
    common = [str(data), "--epochs", "3", "--batch-size", "8", "--threads", "1", "--channels", "8", "16", "16", "16"]
    assert train.main([*common, "--out", str(tmp_path / "straight")]) == 0
    # Stopped by its time budget after epoch 1, then resumed: the same run.
    assert train.main([*common, "--out", str(tmp_path / "resumed"), "--time-budget-min", "1e-9"]) == 0
    assert len((tmp_path / "resumed" / "train.jsonl").read_text().splitlines()) == 1
    assert train.main([*common, "--out", str(tmp_path / "resumed"), "--resume"]) == 0
    capsys.readouterr()
    for name in ("model.safetensors", "training_state/optimizer_state.safetensors"):
        assert (tmp_path / "straight" / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes(), name

    rows = [json.loads(line) for line in (tmp_path / "resumed" / "train.jsonl").read_text().splitlines()]
    assert [row["epoch"] for row in rows] == [1, 2, 3]
    assert all(row["val_loss"] > 0 and set(row["val_loss_by_task"]) == {"push", "reach"} for row in rows)
    summary = json.loads((tmp_path / "straight" / "training.json").read_text())
    assert summary["policy"] == "crt_pixel_mt" and summary["instructions"] == ["push", "reach"]
    # One held-out episode per task (10 % of 3, at least one): 2 x 6 validation samples.
    assert len(summary["settings"]["held_out_episodes"]) == 2 and summary["val_samples"] == 12

    # The trained checkpoint acts on a bus frame through crt-vla's loading path.
    action = Actor(load_policy(str(tmp_path / "resumed"))).act(frame("push"))
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)

    # Resuming with other settings is refused, saying which.
    assert train.main([*common[:-5], "--out", str(tmp_path / "resumed"), "--resume"]) == 2
    assert "channels" in capsys.readouterr().err
    assert train.main([*common, "--out", str(tmp_path / "nothing"), "--resume"]) == 2


def test_the_single_task_policy_still_trains_from_npz_folders(tmp_path):
    rng = np.random.default_rng(1)
    folder = tmp_path / "npz"
    folder.mkdir()
    n = 12
    np.savez(folder / "metaworld__reach-v3.npz", image=rng.integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8),
             state=rng.normal(size=(n, 4)).astype(np.float32), action=rng.uniform(-1, 1, (n, 4)).astype(np.float32),
             episode=np.repeat(np.arange(3), 4).astype(np.int32))
    (folder / "collect.json").write_text(json.dumps({"seed": 100, "size": SIZE, "camera": "corner2", "noise": [0.0],
                                                     "tasks": [{"task": "metaworld/reach-v3"}]}))
    assert train.main([str(folder), "--out", str(tmp_path / "policy"), "--epochs", "1", "--batch-size", "4",
                       "--threads", "1"]) == 0
    summary = json.loads((tmp_path / "policy" / "training.json").read_text())
    assert summary["policy"] == "crt_pixel" and summary["val_samples"] == 0  # no split: as it was trained
    assert "val_loss" not in json.loads((tmp_path / "policy" / "train.jsonl").read_text())
    assert load_policy(str(tmp_path / "policy")).type == "crt_pixel"
