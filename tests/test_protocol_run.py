"""``crt-eval --protocol`` end to end on a loopback bus: a small dev protocol, run whole, run
interrupted then resumed, run as two shards side by side, and run by one shard alone (which helps
with the other's share) gives the same episodes; a file that is not the pinned one is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from crt_bridge.bus.health import directory_sha256, file_sha256

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"
# What every protocol here pins: the policy and the CRT, by sha256.
PINS = """[policy]
path = "{policy}"
sha256 = "{policy_sha}"
[crt]
model = "{model}"
sha256 = "{model_sha}"
"""
PROTOCOL = """
name = "tiny-dev"
purpose = "dev"
benchmark = "metaworld"
tasks = ["reach-v3"]
scene_seeds = [500]
episodes_per_task = 2
max_steps = 3
size = 120
corruptions = ["centered-square"]
gated = true
""" + PINS + """detector = "{detector}"
detector_sha256 = "{detector_sha}"
threshold = 0.5
"""


def protocol_file(tmp_path: Path, model_sha: str | None = None) -> Path:
    from crt_bridge.vla.pixel_policy import random_checkpoint

    policy = tmp_path / "policy"
    if not policy.exists():
        random_checkpoint(policy, size=120, seed=0)
    model, detector = FIXTURES / "crt-tiny.onnx", FIXTURES / "detector-dark.onnx"
    path = tmp_path / ("protocol.toml" if model_sha is None else "wrong.toml")
    path.write_text(PROTOCOL.format(policy=policy, policy_sha=directory_sha256(policy), model=model,
                                    model_sha=model_sha or file_sha256(model), detector=detector,
                                    detector_sha=file_sha256(detector)))
    return path


def crt_eval_command(protocol: Path, out: Path, port: int, bin_dir: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "crt_bridge.eval.cli", "--protocol", str(protocol), "--out", str(out),
            "--zenoh-port", str(port), "--bin-dir", bin_dir, "--no-progress", *extra]


def crt_eval(protocol: Path, out: Path, port: int, bin_dir: str) -> subprocess.CompletedProcess:
    return subprocess.run(crt_eval_command(protocol, out, port, bin_dir), capture_output=True, text=True,
                          timeout=600)


def episodes(out: Path) -> list[tuple]:
    lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return sorted((r["condition"], r["task"], r["episode"], r["scene_hash"], r["success"], r["steps"]) for r in lines)


def test_a_resumed_protocol_run_equals_an_uninterrupted_one(tmp_path, port, rust_bin):
    from crt_bridge.eval.report import markdown

    protocol = protocol_file(tmp_path)
    bin_dir = str(Path(rust_bin("crt-node")).parent)
    whole = crt_eval(protocol, tmp_path / "whole", port, bin_dir)
    assert whole.returncode == 0, whole.stderr[-3000:]
    # clean, clean+crt, the square without and with the CRT, and the two +crt rows gated: 6 x 2.
    assert len(episodes(tmp_path / "whole")) == 12

    # Interrupted after 5 episodes (the log keeps what finished), then resumed.
    resumed = tmp_path / "resumed"
    assert crt_eval(protocol, resumed, port, bin_dir).returncode == 0
    lines = (resumed / "episodes.jsonl").read_text().splitlines()
    (resumed / "episodes.jsonl").write_text("\n".join(lines[:5]) + "\n")
    again = crt_eval(protocol, resumed, port, bin_dir)
    assert again.returncode == 0, again.stderr[-3000:]
    assert episodes(resumed) == episodes(tmp_path / "whole")

    results = json.loads((resumed / "results.json").read_text())
    assert results["protocol"]["name"] == "tiny-dev" and len(results["protocol_sha256"]) == 64
    assert results["git_revision"]
    # What ran, as the nodes reported it: the +crt rows through the model, the gated rows through
    # the detector too.
    assert {c["role"] for c in results["nodes"]["always"]["crt-node"]["components"]} == {"model"}
    assert {c["role"] for c in results["nodes"]["detect"]["crt-node"]["components"]} == {"model", "detector"}
    assert results["nodes"]["always"]["crt-vla"]["components"][0]["sha256"] == directory_sha256(tmp_path / "policy")
    names = [row["name"] for row in results["summary"]]
    assert names[-2:] == ["clean+crt@detect", "centered-square+crt@detect"]
    assert all(row["n"] == 2 for row in results["summary"])
    assert (resumed / "table.md").read_text() == markdown(results)
    # Run again on the whole log: no node starts (none writes a log), the outputs are the same.
    table = (resumed / "table.md").read_text()
    for node_log in (resumed / "logs").rglob("*.log"):
        node_log.unlink()
    whole_again = crt_eval(protocol, resumed, port, bin_dir)
    assert whole_again.returncode == 0, whole_again.stderr[-3000:]
    assert "nothing runs" in whole_again.stderr and not list((resumed / "logs").rglob("*.log"))
    assert (resumed / "table.md").read_text() == table
    # Every episode names the machine whose numerics it ran under: here one, this one.
    from crt_bridge.eval.host import this_host
    host, description = this_host()
    assert list(results["hosts"]) == [host] and sum(results["hosts"][host]["episodes"].values()) == 12
    assert results["hosts"][host]["cpu"] == description["cpu"] and "episodes_without_host" not in results
    assert f"Host: every episode on one machine's numerics, `{host}`" in (resumed / "table.md").read_text()

    # What crt-node did, per condition, summed from each episode's counts (so a resumed run has
    # them too): the always-gate rows restored every image; the dark-frame detector passes every
    # bright Meta-World frame through, so the gated clean row restored none.
    counts = results["crt_node_by_condition"]
    assert counts["clean+crt"]["crt_frames_out"] > 0 and counts["clean+crt"]["gate_passed_through"] == 0
    gated = counts["clean+crt@detect"]
    assert gated["crt_frames_out"] > 0 and gated["gate_passed_through"] == gated["crt_frames_out"]
    assert all(row["restore_failed"] == 0 for row in counts.values())
    n = gated["crt_frames_out"]  # one camera
    assert (f"Detect gate, images passed through unrestored: clean+crt@detect {n} of {n} (100.0 %); "
            "centered-square+crt@detect") in (resumed / "table.md").read_text()


def test_two_shards_side_by_side_give_the_whole_run(tmp_path, port, another_port, rust_bin):
    """Two shards, each on its own bus, appending to one folder at once: together they hold every
    episode of an uninterrupted run, each once, and the outputs are of the whole log."""
    from crt_bridge.eval.report import markdown

    protocol = protocol_file(tmp_path)
    bin_dir = str(Path(rust_bin("crt-node")).parent)
    whole = crt_eval(protocol, tmp_path / "whole", port, bin_dir)
    assert whole.returncode == 0, whole.stderr[-3000:]

    shared = tmp_path / "sharded"
    shards = [subprocess.Popen(crt_eval_command(protocol, shared, shard_port, bin_dir, "--shard", f"{i}/2"),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
              for i, shard_port in ((1, port), (2, another_port))]
    for shard in shards:
        _, err = shard.communicate(timeout=600)
        assert shard.returncode == 0, err[-3000:]
    assert episodes(shared) == episodes(tmp_path / "whole")
    results = json.loads((shared / "results.json").read_text())
    assert results["episodes"] == 12 and all(row["n"] == 2 for row in results["summary"])
    assert set(results["nodes"]) == {"always", "detect"}
    assert (shared / "table.md").read_text() == markdown(results)
    # Each shard's nodes wrote their own logs.
    for i in (1, 2):
        assert (shared / "logs" / f"shard-{i}-of-2" / "crt-node.log").is_file()


def test_a_shard_is_written_i_of_n():
    from crt_bridge.eval.protocol_run import Shard
    from crt_bridge.eval.table import Condition

    conditions = [Condition(name, False) for name in "abcdef"]
    # Dealt 1, 2, 2, 1, 1, 2: each shard gets one of every (unrestored, +crt) neighbour pair.
    assert [c.corruption for c in Shard.parse("1/2").take(conditions)] == ["a", "d", "e"]
    assert [c.corruption for c in Shard.parse("2/2").take(conditions)] == ["b", "c", "f"]
    thirds = [Shard.parse(f"{i}/3").take(conditions) for i in (1, 2, 3)]
    assert sorted(c.corruption for shard in thirds for c in shard) == list("abcdef")
    assert Shard().take(conditions) == conditions
    for wrong in ("0/2", "3/2", "2", "a/b"):
        with pytest.raises(ValueError, match="--shard"):
            Shard.parse(wrong)


def test_a_lone_shard_helps_with_the_others_share_and_runs_the_whole_protocol(tmp_path, port, rust_bin):
    """A shard whose share is done takes the other shards' unfinished episodes, so shard 2 of 2
    run alone leaves nothing undone, and its episodes are those of an unsharded run."""
    protocol = protocol_file(tmp_path)
    bin_dir = str(Path(rust_bin("crt-node")).parent)
    whole = crt_eval(protocol, tmp_path / "whole", port, bin_dir)
    assert whole.returncode == 0, whole.stderr[-3000:]
    alone = subprocess.run(crt_eval_command(protocol, tmp_path / "alone", port, bin_dir, "--shard", "2/2"),
                           capture_output=True, text=True, timeout=600)
    assert alone.returncode == 0, alone.stderr[-3000:]
    assert episodes(tmp_path / "alone") == episodes(tmp_path / "whole")
    assert "helping with clean+crt" in alone.stderr  # shard 1's first condition, taken last
    assert not (tmp_path / "alone" / ".running-episodes.json").exists()


def planned(*numbers: int) -> list:
    from crt_bridge.eval.protocol import PlannedEpisode, Scene

    return [PlannedEpisode("reach-v3", n, Scene(500, n)) for n in numbers]


def test_processes_on_one_folder_claim_distinct_episodes(tmp_path):
    """Each process claims the episode it runs: the next process to ask gets another, from the
    start or (a helper) from the end; a claim ends with its episode logged or released, or with
    its process (a killed run's claims do not block a resume)."""
    from types import SimpleNamespace

    from crt_bridge.eval.protocol_run import CLAIMS, EpisodeLog

    protocol = SimpleNamespace(sha256="ab" * 32)
    path = tmp_path / "episodes.jsonl"
    owner, helper = EpisodeLog(path, protocol), EpisodeLog(path, protocol)
    episodes = planned(0, 1, 2, 3)
    assert owner.claim_next("clean", episodes).episode == 0
    assert helper.claim_next("clean", episodes, from_end=True).episode == 3
    assert helper.claim_next("clean", episodes).episode == 1  # 0 is the owner's
    assert owner.claim_next("noise", episodes).episode == 0  # another condition's episode 0 is free

    owner.append({"protocol_sha256": protocol.sha256, "condition": "clean", "task": "reach-v3", "episode": 0,
                  "scene_hash": "00"})
    owner.release("clean", "reach-v3", 0)
    helper.release("clean", "reach-v3", 1)  # stopped before it finished: free again
    assert owner.claim_next("clean", episodes).episode == 1
    assert owner.claim_next("clean", episodes).episode == 2
    assert helper.claim_next("clean", episodes) is None  # 0 logged, 1 and 2 the owner's, 3 its own

    # Claims left by a process that was killed: ignored once it is gone.
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    entries = json.loads((tmp_path / CLAIMS).read_text())
    (tmp_path / CLAIMS).write_text(json.dumps([e | {"pid": int(gone.stdout)} for e in entries]))
    resumed = EpisodeLog(path, protocol)
    assert resumed.claim_next("clean", episodes).episode == 1
    # ... and so are those of a process whose pid a later one was given (this one, started later).
    entries = json.loads((tmp_path / CLAIMS).read_text())
    assert entries[-1]["pid"] == os.getpid() and entries[-1]["started"] is not None
    (tmp_path / CLAIMS).write_text(json.dumps([e | {"started": e["started"] - 1} for e in entries]))
    assert resumed.claim_next("clean", episodes).episode == 1
    resumed.release("clean", "reach-v3", 1)
    assert not (tmp_path / CLAIMS).exists()  # no live claim left, no file left


def test_an_episode_logged_twice_is_refused_not_counted_twice(tmp_path):
    """An episode logged by a process that did not claim it (an older crt-eval on the same folder)
    is refused at the second append, and a log holding an episode twice is refused, so no table
    counts it twice; so is a scene a (condition, task) already had, whoever logged it."""
    from types import SimpleNamespace

    from crt_bridge.eval.graph import EvalError
    from crt_bridge.eval.protocol_run import EpisodeLog

    protocol = SimpleNamespace(sha256="ab" * 32)
    record = {"protocol_sha256": protocol.sha256, "condition": "clean", "task": "reach-v3", "episode": 0,
              "scene_hash": "0123456789abcdef"}
    path = tmp_path / "episodes.jsonl"
    first, second = EpisodeLog(path, protocol), EpisodeLog(path, protocol)
    first.append(record)
    with pytest.raises(EvalError, match="already in the log"):
        second.append(record)
    with pytest.raises(EvalError, match="the scene of episode 0 again"):
        second.append(record | {"episode": 1})
    assert len(path.read_text().splitlines()) == 1
    path.write_text(path.read_text() * 2)
    with pytest.raises(EvalError, match="logged twice"):
        EpisodeLog(path, protocol)


def test_a_file_that_is_not_the_pinned_one_is_refused(tmp_path, port, rust_bin):
    wrong = protocol_file(tmp_path, model_sha="0" * 64)
    run = crt_eval(wrong, tmp_path / "out", port, str(Path(rust_bin("crt-node")).parent))
    assert run.returncode == 1
    assert "crt.model" in run.stderr and "the protocol pins 0000" in run.stderr


def test_a_running_node_that_runs_another_model_is_refused(tmp_path, port, rust_bin, spawn):
    """A crt-node already on the bus decides what +crt means: one with another model is refused."""
    from crt_bridge.bus import open_session
    from crt_bridge.bus.health import read_health

    protocol = protocol_file(tmp_path)
    spawn(rust_bin("crt-node"), "--model", str(FIXTURES / "identity-dynamic.onnx"), "--zenoh-port", str(port))
    session = open_session(port=port)
    try:
        assert read_health(session, "crt-node", patience=30).components[0].id == "identity"
    finally:
        session.close()
    run = crt_eval(protocol, tmp_path / "out", port, str(Path(rust_bin("crt-node")).parent))
    assert run.returncode == 1, run.stderr[-2000:]
    assert "the running crt-node is not the one asked for" in run.stderr
    assert "identity-dynamic.onnx" in run.stderr and "sha256 differs" in run.stderr


LIBERO_PROTOCOL = """
name = "tiny-libero-dev"
purpose = "dev"
benchmark = "libero"
tasks = ["libero_10/0"]
scene_seeds = [500]
episodes_per_task = 2
max_steps = 2
size = 64
render_quality = "fast"
corruptions = ["water-drops"]
""" + PINS


# libero_10/0's instruction, as the suite states it (the policy is refused a task it does not know).
LIBERO_TASK_0 = "put both the alphabet soup and the tomato sauce in the basket"


def test_a_libero_protocol_runs_its_dev_init_states_with_both_cameras(tmp_path, port, rust_bin):
    """The LIBERO runner through the bus: every episode runs its steps without a lockstep timeout,
    scenes are the suite's dev init states and look the same in every condition (so each +crt row
    pairs with its unrestored row), and the table names the two cameras the simulator rendered.
    The policy reads both cameras, and crt-vla answers no frame that lacks one of them (a lockstep
    timeout here), so every step answered is both images reaching the policy, restored ones too."""
    from crt_bridge.sim.seeds import DEV_INIT_STATES
    from crt_bridge.vla.pixel_mt_policy import random_checkpoint

    policy = tmp_path / "policy"
    random_checkpoint(policy, [LIBERO_TASK_0], camera=["agentview", "wrist"], size=64, seed=0, state_dim=8,
                      action_dim=7)
    model = FIXTURES / "crt-tiny.onnx"
    protocol = tmp_path / "libero.toml"
    protocol.write_text(LIBERO_PROTOCOL.format(policy=policy, policy_sha=directory_sha256(policy), model=model,
                                               model_sha=file_sha256(model)))
    run = crt_eval(protocol, tmp_path / "out", port, str(Path(rust_bin("crt-node")).parent))
    assert run.returncode == 0, run.stderr[-3000:]
    records = [json.loads(line) for line in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    # clean, clean+crt, drops, drops+crt: two scenes each.
    assert len(records) == 8 and all(r["steps"] == 2 and r["timeouts"] == 0 for r in records)
    scenes = {(r["scene_seed"], r["variation"]) for r in records}
    assert len(scenes) == 2 and all(seed == 500 and state in DEV_INIT_STATES for seed, state in scenes)
    by_scene = {}
    for r in records:
        by_scene.setdefault((r["scene_seed"], r["variation"]), set()).add(r["scene_hash"])
    assert all(len(hashes) == 1 for hashes in by_scene.values()), "a scene looked different in another condition"
    table = (tmp_path / "out" / "table.md").read_text()
    assert "64² `agentview`, `wrist`" in table and "water-drops+crt" in table
