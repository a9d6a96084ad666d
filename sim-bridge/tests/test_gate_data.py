"""Render styles (the corruption detector's data): the closed loop's style is untouched, jitter is
seeded per episode and undone, supersampling averages areas, and the split files keep held-out
tasks and styles out of training."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from crt_bridge.data.gate_sets import SplitError, check_split, corruption_seed, load_split, plan, scene_of
from crt_bridge.sim.render_styles import STYLES, downsample

REPO = Path(__file__).resolve().parents[2]
SPLITS = {name: REPO / "models" / "gate" / f"{name}.toml" for name in ("metaworld", "libero")}


def test_downsample_averages_each_block():
    image = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    small = downsample(image, 2)
    assert small.shape == (2, 2, 3)
    assert small[0, 0, 0] == round(np.mean(image[:2, :2, 0]))
    assert downsample(image, 1) is image


def test_the_fast_style_leaves_the_scene_as_it_was(gl):
    from crt_bridge.sim.metaworld import MetaWorldSim

    plain = MetaWorldSim("reach-v3", seed=5, width=48, height=48)
    styled = MetaWorldSim("reach-v3", seed=5, width=48, height=48, render_style="fast")
    try:
        lights = plain._env.model.light_diffuse.copy()
        a, b = plain.reset(2), styled.reset(2)
        assert np.array_equal(a.images["corner2"], b.images["corner2"])
        assert styled.style_draw == {}
        assert np.array_equal(styled._env.model.light_diffuse, lights)
    finally:
        plain.close()
        styled.close()


def test_jitter_is_seeded_per_episode_and_drawn_around_the_original_scene(gl):
    from crt_bridge.sim.metaworld import MetaWorldSim

    first = MetaWorldSim("reach-v3", seed=5, width=48, height=48, render_style="relit")
    second = MetaWorldSim("reach-v3", seed=5, width=48, height=48, render_style="relit")
    try:
        camera = first._env.model.camera("corner2").id
        original = first._jitter._original["cam_pos"][camera].copy()
        a = first.reset(1)
        draw = first.style_draw
        b = second.reset(1)
        assert draw == second.style_draw and np.array_equal(a.images["corner2"], b.images["corner2"])
        first.reset(2)
        assert first.style_draw != draw, "two episodes drew the same jitter"
        # Each episode's move is from the original pose, not from the last episode's.
        moved = first._env.model.cam_pos[camera] - original
        assert np.allclose(moved, first.style_draw["camera_offset"][camera], atol=1e-4)
        assert np.abs(moved).max() <= STYLES["relit"].camera_m
        first._jitter.restore()
        assert np.array_equal(first._env.model.cam_pos[camera], original)
    finally:
        first.close()
        second.close()


def test_unknown_styles_are_refused(gl):
    from crt_bridge.sim.metaworld import MetaWorldSim

    with pytest.raises(ValueError, match="unknown render style"):
        MetaWorldSim("reach-v3", seed=0, width=32, height=32, render_style="glossy")


@pytest.mark.parametrize("benchmark", sorted(SPLITS))
def test_the_shipped_split_files_hold_tasks_and_styles_out_of_training(benchmark):
    split = load_split(SPLITS[benchmark])
    plans = plan(split)
    by_split = {name: [p for p in plans if p.split == name] for name in ("train", "dev", "test")}
    tasks = {name: {t for p in items for t in p.tasks} for name, items in by_split.items()}
    styles = {name: {p.style for p in items if not p.loop_style} for name, items in by_split.items()}
    assert not tasks["train"] & tasks["test"] and not tasks["train"] & tasks["dev"] and not tasks["dev"] & tasks["test"]
    assert not styles["train"] & styles["test"] and not styles["train"] & styles["dev"]
    # Where the file names scenes (LIBERO: tasks share scenes), no held-out scene is trained on.
    scenes = {name: {scene_of(t, split.get("scenes", {})) for t in found} for name, found in tasks.items()}
    assert not scenes["train"] & (scenes["dev"] | scenes["test"]) and not scenes["dev"] & scenes["test"]
    if benchmark == "libero":
        assert all(task in split["scenes"] for found in tasks.values() for task in found)
    # Every frame draws its own corruption: no two paired sets share a seed.
    seeds = [corruption_seed(p, 0) for p in plans]
    assert len(set(seeds)) == len(seeds)
    # Dev and test are judged on the paper's five at the paper's parameters.
    paper = set(split["corruptions"]["paper"])
    for name in ("dev", "test"):
        assert {p.spec for p in by_split[name] if p.label == "restore"} == paper


def test_the_metaworld_test_split_holds_the_pixel_policys_tasks():
    protocol = tomllib.loads((REPO / "eval" / "protocols" / "metaworld-pixel-test.toml").read_text())
    split = load_split(SPLITS["metaworld"])
    assert set(protocol["tasks"]) <= set(split["test"]["tasks"])


@pytest.mark.parametrize("leak", ["task", "style", "scene"])
def test_a_split_that_leaks_into_training_is_refused(leak):
    split = copy.deepcopy(load_split(SPLITS["libero" if leak == "scene" else "metaworld"]))
    if leak == "task":
        split["train"]["tasks"].append(split["test"]["tasks"][0])
    elif leak == "style":
        split["train"]["styles"].append(split["test"]["styles"][0])
    else:  # another task of a test scene
        split["train"]["task_groups"][1].append("libero_90/50")
        split["scenes"]["libero_90/50"] = split["scenes"][split["test"]["tasks"][0]]
    with pytest.raises(SplitError, match="share"):
        check_split(split)


TINY_SPLIT = """
benchmark = "metaworld"
size = 32
cameras = ["corner2"]
every = 3
max_steps = 6
[train]
seed = 21
episodes = 1
styles = ["fast-jitter"]
tasks = ["reach-v3", "push-v3"]
groups = 2
[dev]
seed = 600
episodes = 1
styles = ["relit"]
tasks = ["door-open-v3"]
[test]
seed = 700
episodes = 1
styles = ["relit"]
loop_style = "fast"
tasks = ["button-press-topdown-v3"]
[corruptions]
train = [["gaussian-noise:0.1", "gaussian-noise:0.3"]]
paper = ["gaussian-noise:0.2"]
pass_through_train = [["jpeg@2", "jpeg@4"]]
pass_through_test = ["motion-blur@3"]
"""


def test_gate_sets_are_built_labelled_and_resumed(gl, tmp_path):
    from crt_bridge.data.gate_sets import build_gate_sets, read_sets

    split = tmp_path / "split.toml"
    split.write_text(TINY_SPLIT)
    out = tmp_path / "sets"
    plans = build_gate_sets(split, out)
    assert read_sets(out / "sets.json") == plans
    # Train: two groups, each with one noise severity and one JPEG severity of its own.
    train = [p for p in plans if p.split == "train"]
    assert sorted((p.tasks, p.spec, p.label) for p in train) == [
        (("push-v3",), "gaussian-noise:0.3", "restore"), (("push-v3",), "jpeg@4", "pass"),
        (("reach-v3",), "gaussian-noise:0.1", "restore"), (("reach-v3",), "jpeg@2", "pass"),
    ]
    test = [p for p in plans if p.split == "test"]
    assert {(p.style, p.spec, p.loop_style) for p in test} == {
        ("relit", "gaussian-noise:0.2", False), ("relit", "motion-blur@3", False),
        ("fast", "gaussian-noise:0.2", True), ("fast", "motion-blur@3", True),
    }
    for p in plans:
        meta = (out / p.clean / "meta.json").read_text()
        assert f'"render_style": "{p.style}"' in meta
        assert (out / p.path / "pairs.jsonl").read_text().count("\n") >= 2
    # A stopped run resumes: finished sets are kept, the unfinished one is made again.
    clean_index = out / train[0].clean / "index.jsonl"
    before = clean_index.stat().st_mtime_ns
    (out / test[0].path / "DONE").unlink()
    build_gate_sets(split, out)
    assert clean_index.stat().st_mtime_ns == before
    assert (out / test[0].path / "DONE").exists()
    # A finished set of other tasks is made again, and so are the paired sets made from it.
    split.write_text(TINY_SPLIT.replace('tasks = ["button-press-topdown-v3"]', 'tasks = ["handle-press-v3"]'))
    build_gate_sets(split, out)
    for p in test:
        assert "handle-press-v3" in (out / p.clean / "meta.json").read_text()
        assert "handle-press-v3" in (out / p.path / "pairs.jsonl").read_text()
    assert clean_index.stat().st_mtime_ns == before
    # ... and so is one of another draw: a new seed is a new test split, never the old frames.
    split.write_text(
        TINY_SPLIT.replace('tasks = ["button-press-topdown-v3"]', 'tasks = ["handle-press-v3"]').replace(
            "seed = 700", "seed = 701"
        )
    )
    build_gate_sets(split, out)
    for p in test:
        assert '"seed": 701' in (out / p.clean / "meta.json").read_text()
    assert clean_index.stat().st_mtime_ns == before
