"""``python -m crt_bridge.vla.rebuild``: a checkpoint's demonstrations collected again from its
provenance, task by task, and checked episode by episode against the record (the collector here is
a stand-in that writes what a collection would; the real collector's replay is in
``results/libero3-chunk10-s2-numerics/``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from crt_bridge.vla.rebuild import differences, episodes_differing, main, one_task_argv, plan, training_order

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "libero10-3task-chunk10-s2"


def episode(scene: int, steps: int, success: bool = True) -> dict:
    return {"task": "libero_10/7", "scene": [2, scene], "sigma": 0.1 * (scene % 3), "steps": steps,
            "success": success, "rollout_s": 1.0}


def test_each_recorded_collection_runs_again_with_its_own_task_alone():
    argv = ["runs/vla/libero10-fast", "--format", "lerobot", "--per-task", "--seed", "0", "--episodes", "30",
            "--task", "libero_10/1", "--task", "libero_10/5", "--noise", "0.0", "0.1"]
    assert one_task_argv(argv, "libero_10/5", Path("OUT/x")) == [
        "OUT/x", "--format", "lerobot", "--per-task", "--seed", "0", "--episodes", "30", "--noise", "0.0", "0.1",
        "--task", "libero_10/5"]
    with pytest.raises(ValueError, match="not a --per-task collection"):
        one_task_argv(["out", "--task", "libero_10/1"], "libero_10/1", Path("OUT/x"))


def test_the_shipped_checkpoints_data_is_planned_in_its_training_order():
    """The third LIBERO policy's eight recorded collections, each into its own folder, and the
    datasets listed in the order its training.json read them."""
    collections = plan(CHECKPOINT, Path("OUT"))
    assert len(collections) == 8 and len({c.out for c in collections}) == 8
    assert all(c.argv[-2:] == ["--task", c.task] and c.argv.count("--task") == 1 for c in collections)
    order = training_order(CHECKPOINT, collections)
    recorded = json.loads((CHECKPOINT / "provenance" / "training.json").read_text())["settings"]["data"]
    assert [p.parts[-1] for p in order] == [Path(s).parts[-1] for s in recorded]
    assert order[-1] == Path("OUT/libero10-fast-s2-task7-libero_10__7/tasks/libero_10__7")


def test_an_episode_that_went_otherwise_is_a_difference():
    recorded = [episode(0, 305), episode(1, 323), episode(2, 520, False)]
    assert differences(recorded, [dict(e, rollout_s=9.0) for e in recorded]) == []  # timing is not the data
    assert differences(recorded, [recorded[0], episode(1, 324), recorded[2]]) == ["episode 1: steps 323 -> 324"]
    assert differences(recorded, recorded[:2]) == ["2 episodes where the record has 3"]
    assert episodes_differing(recorded, recorded) == 0
    assert episodes_differing(recorded, [recorded[0], episode(1, 324)]) == 2  # one went otherwise, one is missing


def fake_checkpoint(tmp_path: Path, episodes: list[dict]) -> Path:
    checkpoint = tmp_path / "checkpoint"
    (checkpoint / "provenance").mkdir(parents=True)
    record = {"argv": ["runs/vla/demo-s2", "--format", "lerobot", "--per-task", "--seed", "2", "--task", "libero_10/7"],
              "tasks": [{"task": "libero_10/7"}], "episode_log": episodes}
    (checkpoint / "provenance" / "collect-s2-libero_10__7.json").write_text(json.dumps(record))
    (checkpoint / "provenance" / "training.json").write_text(json.dumps(
        {"settings": {"data": ["/elsewhere/runs/vla/demo-s2/tasks/libero_10__7"]}}))
    return checkpoint


def fake_collector(tmp_path: Path, episodes: list[dict]) -> str:
    """A collector that writes ``episodes`` as a per-task collection's record, as crt-vla-collect does."""
    script = tmp_path / "collector.py"
    script.write_text(
        "import json, sys\nfrom pathlib import Path\n"
        "out, task = Path(sys.argv[1]), sys.argv[sys.argv.index('--task') + 1]\n"
        "root = out / 'tasks' / task.replace('/', '__')\nroot.mkdir(parents=True)\n"
        f"(root / 'collect.json').write_text(json.dumps({{'episode_log': {episodes!r}}}))\n")
    wrapper = tmp_path / "collector"
    wrapper.write_text(f"#!/bin/sh\nexec {sys.executable} {script} \"$@\"\n")
    wrapper.chmod(0o755)
    return str(wrapper)


def test_a_rebuild_that_replays_lists_the_datasets_and_one_that_does_not_fails(tmp_path, capsys):
    recorded = [episode(0, 305), episode(1, 323)]
    checkpoint = fake_checkpoint(tmp_path, recorded)
    out = tmp_path / "rebuilt"
    assert main([str(checkpoint), "--out", str(out), "--collector", fake_collector(tmp_path, recorded)]) == 0
    printed = capsys.readouterr().out
    assert "the same as the record, 2 episodes" in printed
    assert printed.strip().splitlines()[-1] == str(out / "demo-s2-libero_10__7" / "tasks" / "libero_10__7")

    other = tmp_path / "other"
    other.mkdir()
    elsewhere = tmp_path / "rebuilt-otherwise"
    assert main([str(checkpoint), "--out", str(elsewhere), "--collector",
                 fake_collector(other, [episode(0, 305), episode(1, 400, False)])]) == 1
    printed = capsys.readouterr()
    assert "episode 1: steps 323 -> 400, success True -> False" in printed.err
    assert "1 of 2 episodes went otherwise than recorded" in printed.err
    assert printed.out.strip().splitlines()[-1].endswith("libero_10__7"), "still listed, for training"
    broken = tmp_path / "broken"
    broken.write_text("#!/bin/sh\nexit 3\n")
    broken.chmod(0o755)
    assert main([str(checkpoint), "--out", str(tmp_path / "none"), "--collector", str(broken)]) == 2
    assert "crt-vla-collect exited 3" in capsys.readouterr().err
