"""Expert demonstrations as a LeRobotDataset v3: what ``crt-vla-collect --format lerobot`` writes
comes back through LeRobot's own ``LeRobotDataset`` and a torch DataLoader frame for frame (images,
states, actions, task strings, episode boundaries); failed episodes are dropped and counted; the
collector refuses test seeds; and the simulator's episodes land with their instructions."""

import json

import numpy as np
import pytest

from crt_bridge.vla import collect
from crt_bridge.vla.collect import Episode
from crt_bridge.vla.dataset import DatasetExists, load_training_arrays, write_lerobot

SIZE = 16
CAMERAS = ["corner2", "gripperPOV"]
REPO_ID = "crt/test-round-trip"


pytestmark = pytest.mark.usefixtures("lerobot_offline")


def synthetic(task: str, instruction: str, steps: int, seed: int, success: bool = True) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(task=task, instruction=instruction, sigma=0.1, scene=(seed, 0), success=success,
                   images={camera: [rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for _ in range(steps)]
                           for camera in CAMERAS},
                   states=[rng.normal(size=4).astype(np.float32) for _ in range(steps)],
                   actions=[rng.uniform(-1, 1, size=4).astype(np.float32) for _ in range(steps)])


def test_the_dataset_round_trips_through_lerobots_loader(tmp_path):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    written = [synthetic("metaworld/reach-v3", "reach", 3, seed=1),
               synthetic("metaworld/reach-v3", "reach", 4, seed=2, success=False),  # dropped
               synthetic("metaworld/reach-v3", "reach", 5, seed=3),
               synthetic("metaworld/drawer-close-v3", "drawer close", 2, seed=4)]
    root = tmp_path / "demos"
    provenance = write_lerobot(root, iter(written), repo_id=REPO_ID, cameras=CAMERAS, size=SIZE)
    kept = [episode for episode in written if episode.success]
    assert provenance["episodes"] == 3 and provenance["frames"] == 10 and provenance["dropped"] == 1
    by_task = {task["task"]: task for task in provenance["tasks"]}
    assert by_task["metaworld/reach-v3"] | {"wall_s": 0} == {
        "task": "metaworld/reach-v3", "instruction": "reach", "attempted": 3, "kept": 2, "dropped": 1,
        "failed": 1, "frames": 8, "wall_s": 0}
    assert [e["episode_index"] for e in provenance["episode_log"]] == [0, None, 1, 2]
    assert json.loads((root / "collect.json").read_text())["dropped"] == 1

    dataset = LeRobotDataset(REPO_ID, root=root)
    assert (dataset.num_episodes, dataset.num_frames, dataset.fps) == (3, 10, 80)
    assert dataset.meta.info["codebase_version"] == "v3.0" and dataset.meta.robot_type == "sawyer"
    assert sorted(dataset.meta.camera_keys) == [f"observation.images.{c}" for c in sorted(CAMERAS)]
    assert sorted(dataset.meta.tasks.index) == ["drawer close", "reach"]
    episodes = dataset.meta.episodes
    assert list(episodes["dataset_from_index"]) == [0, 3, 8]
    assert list(episodes["dataset_to_index"]) == [3, 8, 10]
    assert list(episodes["length"]) == [3, 5, 2]

    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False, num_workers=0)
    batches = list(loader)
    got = {key: torch.cat([b[key] for b in batches]) for key in batches[0] if key != "task"}
    tasks = [task for b in batches for task in b["task"]]
    frames = [(episode, step) for episode in kept for step in range(episode.steps)]
    assert tasks == [episode.instruction for episode, _ in frames]
    assert got["episode_index"].tolist() == [i for i, e in enumerate(kept) for _ in range(e.steps)]
    assert got["frame_index"].tolist() == [step for _, step in frames]
    assert got["index"].tolist() == list(range(10))
    np.testing.assert_array_equal(got["observation.state"].numpy(), np.stack([e.states[s] for e, s in frames]))
    np.testing.assert_array_equal(got["action"].numpy(), np.stack([e.actions[s] for e, s in frames]))
    for camera in CAMERAS:
        # LeRobot gives images as float (3, H, W) in [0, 1]; PNG is lossless, so x 255 is the original.
        images = (got[f"observation.images.{camera}"] * 255).round().to(torch.uint8).permute(0, 2, 3, 1)
        np.testing.assert_array_equal(images.numpy(), np.stack([e.images[camera][s] for e, s in frames]))

    # The training path reads the same frames (its own task order: sorted instructions).
    arrays = load_training_arrays(root, cameras=["gripperPOV"])
    assert arrays.instructions == ["drawer close", "reach"] and arrays.cameras == ("gripperPOV",)
    assert [arrays.instructions[t] for t in arrays.task_ids] == tasks
    np.testing.assert_array_equal(arrays.images["gripperPOV"].transpose(0, 2, 3, 1),
                                  np.stack([e.images["gripperPOV"][s] for e, s in frames]))
    np.testing.assert_array_equal(arrays.actions, got["action"].numpy())
    np.testing.assert_array_equal(arrays.episodes, got["episode_index"].numpy())

    with pytest.raises(DatasetExists, match="not empty"):
        write_lerobot(root, iter(written), repo_id=REPO_ID, cameras=CAMERAS, size=SIZE)


def test_datasets_given_together_are_read_as_one_data_set(tmp_path):
    # A collection grown by a later one with more tasks: the second's episodes follow the first's,
    # the instructions are one sorted vocabulary, a task in both keeps one index.
    first = [synthetic("metaworld/reach-v3", "reach", 3, seed=1), synthetic("metaworld/reach-v3", "reach", 2, seed=2)]
    second = [synthetic("metaworld/coffee-pull-v3", "coffee pull", 4, seed=3),
              synthetic("metaworld/reach-v3", "reach", 1, seed=4)]
    roots = [tmp_path / "first", tmp_path / "second"]
    for root, episodes in zip(roots, [first, second], strict=True):
        write_lerobot(root, iter(episodes), repo_id=REPO_ID, cameras=CAMERAS, size=SIZE)

    arrays = load_training_arrays(roots)
    frames = [(episode, step) for episode in first + second for step in range(episode.steps)]
    assert arrays.instructions == ["coffee pull", "reach"]
    assert [arrays.instructions[t] for t in arrays.task_ids] == [episode.instruction for episode, _ in frames]
    assert arrays.episodes.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 2, 3]
    assert list(arrays.images) == ["corner2"]  # the first camera, by default
    np.testing.assert_array_equal(arrays.images["corner2"].transpose(0, 2, 3, 1),
                                  np.stack([e.images["corner2"][s] for e, s in frames]))
    np.testing.assert_array_equal(arrays.actions, np.stack([e.actions[s] for e, s in frames]))
    assert [d["episodes"] for d in arrays.meta["datasets"]] == [2, 2] and arrays.meta["root"] == [str(r) for r in roots]

    with pytest.raises(ValueError, match="given twice"):
        load_training_arrays([roots[0], tmp_path / "." / "first"])


def test_the_collector_refuses_every_test_seed_its_scenes_would_use(tmp_path, capsys):
    # 60 episodes from seed 990 are scenes of seeds 990 and 991; from seed 999, of 999 and 1000 (test).
    assert collect.scene_seeds(990, 60) == [990, 991]
    assert collect.scene_of(999, 50) == (1000, 0)
    assert collect.main([str(tmp_path / "x"), "--format", "lerobot", "--task", "reach-v3", "--seed", "999",
                         "--episodes", "51"]) == 2
    assert "seed 1000 is reserved for the test protocols" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_collector_writes_the_experts_episodes_with_their_instructions(gl, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "demos"
    assert collect.main([str(root), "--format", "lerobot", "--task", "reach-v3", "--task", "drawer-close-v3",
                         "--episodes", "2", "--size", "32", "--max-steps", "4", "--seed", "7", "--keep-failed",
                         "--repo-id", REPO_ID]) == 0
    provenance = json.loads((root / "collect.json").read_text())
    # Four steps solve nothing: kept because of --keep-failed, and counted as failed.
    assert [(t["kept"], t["failed"], t["frames"]) for t in provenance["tasks"]] == [(2, 2, 8), (2, 2, 8)]
    assert [e["scene"] for e in provenance["episode_log"]] == [[7, 0], [7, 1], [7, 0], [7, 1]]
    assert [e["sigma"] for e in provenance["episode_log"]] == [0.0, 0.1, 0.0, 0.1]
    dataset = LeRobotDataset(REPO_ID, root=root)
    assert dataset.num_episodes == 4 and dataset.num_frames == 16
    assert [dataset[i]["task"] for i in (0, 8)] == ["reach", "drawer close"]
    assert dataset[0]["observation.images.corner2"].shape == (3, 32, 32)
    # The label is the expert's clean action, in Meta-World's range.
    actions = np.stack([dataset[i]["action"].numpy() for i in range(16)])
    assert np.all(np.abs(actions) <= 1.0) and np.abs(actions).max() > 0


def test_a_collection_records_where_the_camera_stood_and_refuses_to_mix_views(gl, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "near"
    common = [str(root), "--format", "lerobot", "--per-task", "--task", "reach-v3", "--episodes", "1", "--size", "32",
              "--max-steps", "3", "--seed", "7", "--keep-failed", "--repo-id", REPO_ID]
    assert collect.main([*common, "--camera-placement", "lerobot"]) == 0
    assert json.loads((root / "collect.json").read_text())["settings"]["camera_placement"] == "lerobot"
    near = LeRobotDataset(REPO_ID, root=root / "tasks" / "metaworld__reach-v3")
    stock = tmp_path / "stock"
    assert collect.main([str(stock), *common[1:]]) == 0
    assert json.loads((stock / "collect.json").read_text())["settings"]["camera_placement"] == "metaworld"
    far = LeRobotDataset(REPO_ID, root=stock / "tasks" / "metaworld__reach-v3")
    key = "observation.images.corner2"
    assert not np.array_equal(near[0][key].numpy(), far[0][key].numpy())
    assert load_training_arrays([root]).meta["camera_placement"] == "lerobot"
    with pytest.raises(ValueError, match="mix Meta-World camera placements"):
        load_training_arrays([root, stock])  # one policy, one view
    capsys.readouterr()
    # Resuming the near collection with the stock view (the default) is refused, not mixed in.
    assert collect.main(common) == 2
    assert "camera_placement" in capsys.readouterr().err
    assert collect.main([str(tmp_path / "x"), "--format", "npz", "--task", "reach-v3",
                         "--camera-placement", "lerobot"]) == 2
