"""LIBERO-10 demonstrations as a LeRobotDataset v3: what ``crt-vla-collect --format lerobot``
records from the scripted LIBERO expert comes back through LeRobot's own ``LeRobotDataset`` and
DataLoader as the policy sees it (the images ``policy_view`` makes of the render, the 8-float
proprioception, the expert's clean 7-float action, the instruction as the task, 20 fps, a Panda);
the DART noise never touches the gripper; LIBERO's test init states are refused; a per-task
collection carries on after a stop and refuses other settings; one dataset holds one benchmark;
``crt-vla-train`` reads a per-task folder as one data set."""

import dataclasses
import json

import numpy as np
import pytest

from crt_bridge.sim.seeds import TEST_INIT_STATES, TRAINING_INIT_STATES, ReservedSeedRefused, refuse_test_init_state
from crt_bridge.vla import collect, train
from crt_bridge.vla.collect import Episode
from crt_bridge.vla.dataset import (
    FINISHED,
    CollectionMismatch,
    DatasetExists,
    MixedBenchmarks,
    load_training_arrays,
    task_root,
    write_lerobot,
    write_per_task,
)
from crt_bridge.vla.features import policy_view, proprio_state

# "pick up the book and place it in the back compartment of the caddy": the shortest task (~223
# expert steps). LIBERO's resets take ~4 s each, so the collections here are one task, few episodes.
TASK = "libero_10/5"
INSTRUCTION = "pick up the book and place it in the back compartment of the caddy"
CAMERAS = ["agentview", "wrist"]
REPO_ID = "crt/test-libero"
SIZE = 16  # the synthetic episodes'
# Two tasks of synthetic episodes for the per-task layout, with made-up instructions.
TASKS = {"libero_10/5": "pick up the book", "libero_10/0": "put both in the basket"}
SETTINGS = {"benchmark": "libero_10", "size": SIZE, "argv": ["the", "command"]}


pytestmark = pytest.mark.usefixtures("lerobot_offline")


class Recording:
    """A simulator that keeps, per episode, every observation it gave and every action it was given."""

    def __init__(self, sim):
        self.sim = sim
        self.observations: list[list] = []
        self.executed: list[list[np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def reset(self, episode, scene=None):
        obs = self.sim.reset(episode, scene)
        self.observations.append([obs])
        self.executed.append([])
        return obs

    def step(self, action):
        self.executed[-1].append(np.array(action, dtype=np.float32))
        obs = self.sim.step(action)
        self.observations[-1].append(obs)
        return obs


@pytest.fixture
def recorded(monkeypatch):
    """The simulators crt-vla-collect builds, recording."""
    made: list[Recording] = []
    real = collect.make_simulator

    def recording(*args, **kwargs):
        made.append(Recording(real(*args, **kwargs)))
        return made[-1]

    monkeypatch.setattr(collect, "make_simulator", recording)
    return made


def test_a_libero_collection_round_trips_through_lerobot_and_resumes(gl, tmp_path, recorded, capsys):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "demos"
    steps = 5  # the expert needs ~223: every episode fails, and --keep-failed keeps it
    command = [str(out), "--format", "lerobot", "--per-task", "--task", TASK, "--episodes", "2", "--size", "64",
               "--max-steps", str(steps), "--seed", "3", "--noise", "0.0", "0.3", "--keep-failed",
               "--repo-id", REPO_ID]
    assert collect.main(command) == 0
    (sim,) = recorded
    assert sim.cameras == tuple(CAMERAS) and sim.render_quality == "fast"  # LIBERO's defaults
    # Episode e: training init state e % 30, its fixtures drawn from (seed, e).
    assert [episode[0].info["init_state"] for episode in sim.observations] == [0, 1]
    root = task_root(out, TASK)
    assert (root / FINISHED).is_file()
    provenance = json.loads((root / "collect.json").read_text())
    assert [e["scene"] for e in provenance["episode_log"]] == [[3, 0], [3, 1]]
    assert [(e["sigma"], e["steps"], e["success"]) for e in provenance["episode_log"]] == [(0.0, 5, False),
                                                                                          (0.3, 5, False)]
    assert (provenance["benchmark"], provenance["fps"], provenance["robot_type"]) == ("libero_10", 20, "panda")

    dataset = LeRobotDataset(REPO_ID, root=root)
    assert (dataset.num_episodes, dataset.num_frames, dataset.fps, dataset.meta.robot_type) == (2, 10, 20, "panda")
    assert dataset.meta.camera_keys == [f"observation.images.{camera}" for camera in CAMERAS]
    assert dataset.meta.features["observation.state"]["shape"] == (8,)
    assert dataset.meta.features["action"]["shape"] == (7,)
    assert dataset.meta.features["observation.state"]["names"][-2:] == ["gripper_left", "gripper_right"]
    assert list(dataset.meta.tasks.index) == [INSTRUCTION]
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False, num_workers=0)
    batches = list(loader)
    got = {key: torch.cat([b[key] for b in batches]) for key in batches[0] if key != "task"}
    assert [task for b in batches for task in b["task"]] == [INSTRUCTION] * 10
    assert got["episode_index"].tolist() == [0] * steps + [1] * steps

    # What was recorded is what the policy is shown: the render through policy_view (LIBERO's
    # mirror), the proprioception of the state (not the privileged scene after it).
    shown = [obs for episode in sim.observations for obs in episode[:steps]]  # the last obs ends the episode
    for camera in CAMERAS:
        images = (got[f"observation.images.{camera}"] * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
        np.testing.assert_array_equal(images, np.stack([policy_view(TASK, obs.images[camera]) for obs in shown]))
        assert not np.array_equal(images, np.stack([obs.images[camera] for obs in shown]))  # mirrored indeed
    np.testing.assert_array_equal(got["observation.state"].numpy(), np.stack([proprio_state(TASK, obs.state)
                                                                              for obs in shown]))
    assert len(shown[0].state) > 9  # the expert read the privileged scene; the dataset holds none of it

    # The label is the expert's clean action; the executed one is noisy in the arm only.
    labels = got["action"].numpy().reshape(2, steps, 7)
    executed = np.stack([np.stack(actions) for actions in sim.executed])
    assert np.all(np.abs(labels) <= 1.0) and set(np.unique(labels[..., 6])) <= {-1.0, 1.0}
    np.testing.assert_array_equal(executed[0], labels[0])  # sigma 0
    np.testing.assert_array_equal(executed[1, :, 6], labels[1, :, 6])
    assert np.all(executed[1, :, :6] != labels[1, :, :6])

    # The same command again: the finished task is skipped, no simulator is built.
    capsys.readouterr()
    assert collect.main(command) == 0
    assert len(recorded) == 1 and "finished before" in capsys.readouterr().out
    # Other settings on the same folder are refused, saying which.
    assert collect.main([*command, "--camera", "wrist"]) == 2
    assert "cameras ['agentview', 'wrist'] -> ['wrist']" in capsys.readouterr().err
    assert len(recorded) == 1

    # The training path reads the folder: agentview by default, 8 + 7 floats, the instruction.
    arrays = load_training_arrays(out)
    assert (arrays.cameras, arrays.size, arrays.instructions) == (("agentview",), 64, [INSTRUCTION])
    assert arrays.states.shape == (10, 8) and arrays.actions.shape == (10, 7)
    np.testing.assert_array_equal(arrays.images["agentview"],
                                  got["observation.images.agentview"].mul(255).round().byte().numpy())
    assert load_training_arrays(out, cameras=["wrist"]).cameras == ("wrist",)


def test_a_full_expert_episode_is_kept(gl, tmp_path):
    """SLOW (~30-60 s): one whole expert episode of libero_10/5 (~223 steps), one 64² camera."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "demos"
    assert collect.main([str(out), "--format", "lerobot", "--task", TASK, "--episodes", "1", "--size", "64",
                         "--camera", "agentview", "--seed", "0", "--repo-id", REPO_ID]) == 0
    provenance = json.loads((out / "collect.json").read_text())
    (episode,) = provenance["episode_log"]
    assert episode["success"] and episode["episode_index"] == 0 and provenance["dropped"] == 0, episode
    assert 100 < episode["steps"] < provenance["max_steps"] == 520
    assert LeRobotDataset(REPO_ID, root=out).num_frames == episode["steps"]


def test_test_init_states_are_refused(tmp_path, monkeypatch, capsys):
    with pytest.raises(ReservedSeedRefused, match="init state 35 is reserved"):
        refuse_test_init_state(35, "me")
    refuse_test_init_state(34, "me")  # dev: fine for a collector
    # The collector's episodes only ever start from training init states, however many.
    assert {collect.libero_scene_of(0, e)[1] % 50 for e in range(200)} == set(TRAINING_INIT_STATES)
    assert len({collect.libero_scene_of(0, e) for e in range(200)}) == 200  # each its own fixture draw
    assert collect.main([str(tmp_path / "x"), "--format", "lerobot", "--task", TASK, "--seed", "1000"]) == 2
    assert "seed 1000 is reserved" in capsys.readouterr().err
    # A scene rule that reached a test init state would be refused before anything is built.
    leaky = dataclasses.replace(collect.RECIPES["libero_10"], scene_of=lambda seed, e: (seed, TEST_INIT_STATES[e]))
    monkeypatch.setitem(collect.RECIPES, "libero_10", leaky)
    assert collect.main([str(tmp_path / "x"), "--format", "lerobot", "--task", TASK, "--episodes", "2"]) == 2
    assert "LIBERO init state 35 is reserved for the test protocols (35-49)" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_one_dataset_holds_one_benchmark(tmp_path, capsys):
    assert collect.main([str(tmp_path / "x"), "--format", "lerobot", "--task", "reach-v3", "--task", TASK]) == 2
    err = capsys.readouterr().err
    assert "one dataset holds one benchmark" in err and "metaworld: metaworld/reach-v3" in err
    assert collect.main([str(tmp_path / "x"), "--task", TASK]) == 2  # npz is Meta-World's
    assert "--format npz is crt_pixel's" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(MixedBenchmarks, match="cannot hold an episode of libero_10/5"):
        write_lerobot(tmp_path / "mw", iter([synthetic(TASK, INSTRUCTION, 2, seed=0)]), repo_id=REPO_ID,
                      cameras=CAMERAS, size=SIZE)


def synthetic(task: str, instruction: str, steps: int, seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(task=task, instruction=instruction, sigma=0.0, scene=(0, seed), success=True,
                   images={camera: [rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8) for _ in range(steps)]
                           for camera in CAMERAS},
                   states=[rng.normal(size=8).astype(np.float32) for _ in range(steps)],
                   actions=[rng.uniform(-1, 1, size=7).astype(np.float32) for _ in range(steps)])


def write_tasks(out, episodes_of, settings=SETTINGS, progress=None) -> dict:
    return write_per_task(out, list(TASKS), episodes_of, repo_id=REPO_ID, cameras=CAMERAS, size=SIZE,
                          benchmark="libero_10", settings=settings, progress=progress)


def two_episodes(task: str) -> list[Episode]:
    """Two episodes of ``task`` (3 and 2 steps for the first task, 4 and 2 for the second)."""
    index = list(TASKS).index(task)
    return [synthetic(task, TASKS[task], 3 + index, seed=2 * index),
            synthetic(task, TASKS[task], 2, seed=2 * index + 1)]


def test_a_stopped_per_task_collection_carries_on_and_refuses_other_settings(tmp_path):
    out = tmp_path / "demos"

    def stopped_in_the_second_task(task):
        yield two_episodes(task)[0]
        if task == "libero_10/0":
            raise KeyboardInterrupt  # the session ends mid-task
        yield two_episodes(task)[1]

    with pytest.raises(KeyboardInterrupt):
        write_tasks(out, stopped_in_the_second_task)
    assert (task_root(out, "libero_10/5") / FINISHED).is_file()
    assert task_root(out, "libero_10/0").is_dir() and not (task_root(out, "libero_10/0") / FINISHED).exists()
    with pytest.raises(ValueError, match="libero_10/0 not collected yet; run its command again"):
        load_training_arrays(out)

    asked, lines = [], []
    done = write_tasks(out, lambda task: asked.append(task) or two_episodes(task), progress=lines.append)
    assert done == {"skipped": ["libero_10/5"], "collected": ["libero_10/0"]} and asked == ["libero_10/0"]
    assert "finished before" in lines[0] and "deleted the unfinished dataset" in lines[1]
    assert json.loads((task_root(out, "libero_10/0") / "collect.json").read_text())["episodes"] == 2

    with pytest.raises(CollectionMismatch, match=r"size 16 -> 32.*\['the', 'command'\]"):
        write_tasks(out, two_episodes, settings={**SETTINGS, "size": 32})
    single = tmp_path / "single"
    write_lerobot(single, iter(two_episodes("libero_10/5")), repo_id=REPO_ID, cameras=CAMERAS, size=SIZE,
                  benchmark="libero_10")
    with pytest.raises(DatasetExists, match="not a per-task collection"):
        write_tasks(single, two_episodes)


def test_training_reads_a_per_task_folder_as_one_data_set(tmp_path):
    out = tmp_path / "demos"
    write_tasks(out, two_episodes)
    arrays = load_training_arrays(out, cameras=["wrist", "agentview"])
    written = two_episodes("libero_10/5") + two_episodes("libero_10/0")  # the collection's task order
    frames = [(episode, step) for episode in written for step in range(episode.steps)]
    # Each dataset numbers its episodes from 0: one after the other here. One sorted vocabulary.
    assert arrays.episodes.tolist() == [i for i, episode in enumerate(written) for _ in range(episode.steps)]
    assert arrays.instructions == sorted(TASKS.values())
    assert [arrays.instructions[t] for t in arrays.task_ids] == [episode.instruction for episode, _ in frames]
    assert arrays.cameras == ("wrist", "agentview")  # in the order asked for
    for camera in CAMERAS:
        np.testing.assert_array_equal(arrays.images[camera].transpose(0, 2, 3, 1),
                                      np.stack([episode.images[camera][step] for episode, step in frames]))
    np.testing.assert_array_equal(arrays.states, np.stack([episode.states[step] for episode, step in frames]))
    np.testing.assert_array_equal(arrays.actions, np.stack([episode.actions[step] for episode, step in frames]))
    assert [d["episodes"] for d in arrays.meta["datasets"]] == [2, 2] and arrays.meta["episodes"] == 4

    # crt-vla-train trains crt_pixel_mt on it, with LIBERO's widths and both cameras.
    policy = tmp_path / "policy"
    assert train.main([str(out), "--out", str(policy), "--epochs", "1", "--batch-size", "4", "--threads", "1",
                       "--channels", "8", "8", "8", "8", "--camera", "agentview", "--camera", "wrist"]) == 0
    config = json.loads((policy / "config.json").read_text())
    assert config["input_features"]["observation.state"]["shape"] == [8]
    assert config["output_features"]["action"]["shape"] == [7]
    assert [k for k in config["input_features"] if k.startswith("observation.images.")] == [
        "observation.images.agentview", "observation.images.wrist"]
    # A camera the data does not hold is refused, naming the ones it does.
    with pytest.raises(ValueError, match="has no observation.images.corner2; its cameras are"):
        load_training_arrays(out, cameras=["agentview", "corner2"])
    with pytest.raises(ValueError, match="named twice"):
        load_training_arrays(out, cameras=["wrist", "wrist"])


def test_a_libero_collection_records_its_renderer_so_another_one_cannot_resume_it():
    from crt_bridge.sim import lean_meshes
    from crt_bridge.vla.collect import RECIPES, renderer_settings

    assert renderer_settings(RECIPES["libero_10"]) == {
        "render_quality": "fast",
        "visual_meshes": {"max_faces": lean_meshes.DEFAULT_MAX_FACES, "algorithm": lean_meshes.ALGORITHM}}
    assert renderer_settings(RECIPES["metaworld"]) == {}  # one fixed renderer: nothing to tell apart
