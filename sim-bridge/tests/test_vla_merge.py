"""``crt-vla-merge``: a per-task collection becomes one LeRobotDataset whose episode ``i`` is
``crt-vla-train``'s episode ``i``, so a checkpoint's held-out episodes can be held out again by
another trainer; a split taken from a run on other data is refused. On that dataset LeRobot's own
``lerobot-train`` trains ACT on the training episodes; ``crt-vla`` loads the checkpoint and acts,
and ``crt-vla-heldout`` scores it on the held-out episodes with ACT's own loss."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crt_bridge.bus.frames import build_frame
from crt_bridge.vla import heldout, merge
from crt_bridge.vla.collect import Episode
from crt_bridge.vla.dataset import load_training_arrays, write_per_task
from crt_bridge.vla.policy import Actor, load_policy
from crt_bridge.vla.train import Samples, split_episodes

SIZE = 8
REPO_ID = "crt/test-merge"


pytestmark = pytest.mark.usefixtures("lerobot_offline")


def episodes_of(task: str):
    seed = {"metaworld/reach-v3": 0, "metaworld/push-v3": 100}[task]
    for e in range(5):
        rng = np.random.default_rng(seed + e)
        steps = 2 + e % 3
        yield Episode(task=task, instruction=task.split("/")[1][:-3], sigma=0.0, scene=(seed, e), success=True,
                      images={"corner2": [rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for _ in range(steps)]},
                      states=[rng.normal(size=4).astype(np.float32) for _ in range(steps)],
                      actions=[rng.uniform(-1, 1, size=4).astype(np.float32) for _ in range(steps)])


def collection(out, tasks):
    write_per_task(out, tasks, episodes_of, repo_id=REPO_ID, cameras=["corner2"], size=SIZE, benchmark="metaworld",
                   settings={"seed": 0, "argv": ["test"]})
    return out


def training_json(path, arrays, held_out):
    """What crt-vla-train records of its data and split (the fields the merge reads)."""
    path.write_text(json.dumps({"data": arrays.meta, "settings": {"held_out_episodes": held_out}}))
    return path


def split_and_merge(tmp_path):
    """Two one-task collections, a crt-vla-train split of them (one episode of each task's five held
    out), and their merge with that split; returns the merge's folder, the arrays and the split."""
    sources = [collection(tmp_path / "a", ["metaworld/reach-v3"]), collection(tmp_path / "b", ["metaworld/push-v3"])]
    arrays = load_training_arrays(sources)
    samples = Samples(arrays.images, arrays.states, arrays.actions, arrays.episodes, arrays.task_ids,
                      arrays.instructions, arrays.cameras, arrays.size, arrays.meta)
    held_out = split_episodes(samples, 0.2, seed=0)
    run = training_json(tmp_path / "training.json", arrays, held_out)
    out = tmp_path / "merged"
    assert merge.main([str(out), *map(str, sources), "--repo-id", REPO_ID, "--held-out-as", str(run)]) == 0
    return out, arrays, held_out


def test_the_merge_keeps_crt_vla_trains_episode_order_and_its_split(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, arrays, held_out = split_and_merge(tmp_path)
    assert len(held_out) == 2
    record = json.loads((out / "merge.json").read_text())
    assert record["held_out_episodes"] == sorted(held_out)
    assert sorted(record["train_episodes"] + record["held_out_episodes"]) == list(range(10))
    assert [d["first_episode"] for d in record["datasets"]] == [0, 5]
    assert record["camera_placement"] == "metaworld"  # the collections' default

    merged = LeRobotDataset(REPO_ID, root=out)
    assert (merged.num_episodes, merged.num_frames) == (10, len(arrays.actions))
    rows = [merged[i] for i in range(merged.num_frames)]
    assert [int(r["episode_index"]) for r in rows] == arrays.episodes.tolist()
    assert [r["task"] for r in rows] == [arrays.instructions[t] for t in arrays.task_ids]
    np.testing.assert_array_equal(np.stack([r["action"].numpy() for r in rows]), arrays.actions)

    # What lerobot-train is given trains on exactly the other episodes.
    train = LeRobotDataset(REPO_ID, root=out, episodes=json.loads(merge.train_episodes(out)))
    assert sorted({int(train[i]["episode_index"]) for i in range(train.num_frames)}) == record["train_episodes"]
    assert train.num_frames == int((~np.isin(arrays.episodes, held_out)).sum())


def test_a_split_from_other_data_and_an_existing_folder_are_refused(tmp_path, capsys):
    sources = [collection(tmp_path / "a", ["metaworld/reach-v3"]), collection(tmp_path / "b", ["metaworld/push-v3"])]
    only_one = load_training_arrays([sources[0]])
    run = training_json(tmp_path / "training.json", only_one, [1])
    assert merge.main([str(tmp_path / "merged"), *map(str, sources), "--held-out-as", str(run)]) == 2
    assert "would name other episodes" in capsys.readouterr().err
    assert not (tmp_path / "merged").exists()

    (tmp_path / "taken").mkdir()
    assert merge.main([str(tmp_path / "taken"), *map(str, sources)]) == 2
    assert "exists" in capsys.readouterr().err


def test_lerobot_trains_act_on_the_merge_and_the_checkpoint_acts_and_is_scored(tmp_path):
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _, held_out = split_and_merge(tmp_path)
    run = tmp_path / "act"
    # A tiny ACT (no VAE, so its own forward gives the loss in eval mode too) for two steps.
    train = subprocess.run(
        [str(Path(sys.executable).parent / "lerobot-train"), f"--dataset.repo_id={REPO_ID}",
         f"--dataset.root={out}", f"--dataset.episodes={merge.train_episodes(out)}", "--policy.type=act",
         "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
         "--policy.use_vae=false", "--policy.chunk_size=2", "--policy.n_action_steps=2", "--policy.dim_model=16",
         "--policy.n_heads=2", "--policy.dim_feedforward=32", "--policy.n_encoder_layers=1", "--steps=2",
         "--batch_size=4", "--save_freq=2", "--num_workers=0", "--wandb.enable=false", "--seed=0",
         f"--output_dir={run}"],
        capture_output=True, text=True, timeout=600, env=os.environ | {"OMP_NUM_THREADS": "1"})
    assert train.returncode == 0, train.stderr[-3000:]
    checkpoint = run / "checkpoints" / "000002" / "pretrained_model"
    assert not [p for p in checkpoint.iterdir() if p.suffix in (".pkl", ".pt", ".bin")]

    loaded = load_policy(str(checkpoint))
    assert loaded.type == "act" and loaded.feature_map.image_features == {"observation.images.corner2": (3, 8, 8)}
    rng = np.random.default_rng(5)
    bus_frame = build_frame(task="metaworld/reach-v3", instruction="reach", episode=0, step=0, seed=0,
                            images={"corner2": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)},
                            state=rng.normal(size=39).astype(np.float32))
    first = Actor(loaded).act(bus_frame)
    assert first.shape == (4,) and np.all(np.isfinite(first))
    np.testing.assert_array_equal(Actor(load_policy(str(checkpoint))).act(bus_frame), first)  # reloads identically

    scores = tmp_path / "heldout.jsonl"
    assert heldout.main([str(out), str(checkpoint), "--batch-size", "3", "--out", str(scores)]) == 0
    row = json.loads(scores.read_text())
    assert row["step"] == 2 and row["held_out_episodes"] == 2 and row["train_episodes"] == 2
    # The score is ACT's own training loss on those frames, in eval mode.
    dataset = LeRobotDataset(REPO_ID, root=out, episodes=held_out,
                             delta_timestamps=resolve_delta_timestamps(loaded.policy.config, dataset_meta(out)))
    with torch.no_grad():
        batch = loaded.preprocessor(next(iter(torch.utils.data.DataLoader(dataset, batch_size=len(dataset)))))
        _, losses = loaded.policy.forward(batch)
    assert row["held_out_l1"] == pytest.approx(losses["l1_loss"], abs=1e-5)
    assert row["train_l1"] != row["held_out_l1"]  # other frames


def test_heldout_refuses_a_dataset_that_holds_nothing_out(tmp_path, capsys):
    assert heldout.main([str(tmp_path), str(tmp_path / "checkpoint")]) == 2
    assert "not a crt-vla-merge dataset" in capsys.readouterr().err


def dataset_meta(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(REPO_ID, root=root)
