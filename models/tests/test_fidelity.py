"""Action fidelity: the policy's action on a restored frame against its action on the clean one,
through the policy's own processors."""

from __future__ import annotations

import json

import pytest

from crt_models.evaluate import BASELINES, CLEAN_ROW, evaluate, fidelity_markdown
from crt_models.fidelity import PolicyProbe

NOISE = ["gaussian-noise:0.05", "gaussian-noise:0.2", "gaussian-noise:0.5"]


@pytest.fixture(scope="module")
def probe_and_sets(make_paired_sets, tmp_path_factory):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    policy = tmp_path_factory.mktemp("policy") / "policy"
    random_checkpoint(policy, camera="corner2", size=32, seed=0)
    sets = make_paired_sets(NOISE, episodes=2, steps=6, size=32, task="metaworld/reach-v3", camera="corner2",
                            state_dim=39)
    return PolicyProbe(str(policy)), sets


def test_identity_on_clean_frames_is_zero_and_noise_moves_the_action_more_as_it_grows(probe_and_sets):
    probe, sets = probe_and_sets
    results = evaluate([str(s) for s in sets], {"identity": BASELINES["identity"]}, limit=None, split="all",
                       probe=probe)
    assert results[CLEAN_ROW]["identity"]["action_fidelity"] == 0.0
    assert results[CLEAN_ROW]["identity"]["n"] == 12
    by_strength = [results[spec]["identity"]["action_fidelity"] for spec in NOISE]
    assert 0 < by_strength[0] < by_strength[1] < by_strength[2], by_strength
    table = fidelity_markdown(results, ["identity"])
    assert f"| {CLEAN_ROW} | 12 | **0.000** |" in table


def test_the_probe_goes_through_the_policys_own_processors(probe_and_sets):
    probe, sets = probe_and_sets
    calls = {"pre": 0, "post": 0}
    loaded = probe.actor.loaded
    pre, post = loaded.preprocessor, loaded.postprocessor

    class Counting:
        def __init__(self, inner, name):
            self.inner, self.name = inner, name

        def __call__(self, value):
            calls[self.name] += 1
            return self.inner(value)

        def reset(self):
            self.inner.reset()

    loaded.preprocessor, loaded.postprocessor = Counting(pre, "pre"), Counting(post, "post")
    try:
        results = evaluate([str(sets[0])], {"identity": BASELINES["identity"]}, limit=3, split="all", probe=probe)
    finally:
        loaded.preprocessor, loaded.postprocessor = pre, post
    # Three noisy frames and three clean ones (the row), each its action, plus each clean frame's own.
    assert calls["pre"] == calls["post"] > 0
    assert results["gaussian-noise:0.05"]["identity"]["n"] == 3


def test_a_paired_set_without_states_is_refused_with_the_reason(make_paired_sets, probe_and_sets):
    probe, _ = probe_and_sets
    (bare,) = make_paired_sets(["gaussian-noise:0.2"], episodes=1, steps=2, size=32, task="metaworld/reach-v3",
                               camera="corner2")
    with pytest.raises(ValueError, match="frames without a state"):
        evaluate([str(bare)], {"identity": BASELINES["identity"]}, limit=None, split="all", probe=probe)


def test_training_logs_action_fidelity_and_selects_on_its_worst_corruption(make_paired_sets, probe_and_sets, tmp_path):
    from conftest import data_args
    from crt_models.train import train

    probe, _ = probe_and_sets
    sets = make_paired_sets(["centered-square", "gaussian-noise:0.2"], episodes=5, steps=4, size=32,
                            task="metaworld/reach-v3", camera="corner2", state_dim=39)
    run = tmp_path / "run"
    train(["--preset", "tiny", *data_args(sets), "--out", str(run), "--amp", "none", "--quiet", "--batch-size", "4",
           "--crop", "32", "--epochs", "2", "--select", "action-fidelity", "--policy", probe.path])

    epochs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    fidelity = epochs[-1]["val"]["action_fidelity"]
    assert set(fidelity) == {"centered-square:0.3", "gaussian-noise:0.2", "clean"}
    assert all(value >= 0 for value in fidelity.values())
    best = json.loads((run / "best.json").read_text())
    assert best["select"] == "action-fidelity"
    scores = [-max(v for k, v in e["val"]["action_fidelity"].items() if k != "clean") for e in epochs]
    assert best["score"] == max(scores) and best["epoch"] == 1 + scores.index(max(scores))


def test_action_fidelity_selection_needs_a_policy(tmp_path):
    from crt_models.config import TrainError
    from crt_models.train import train

    with pytest.raises(TrainError, match="needs --policy"):
        train(["--preset", "tiny", "--data", str(tmp_path), "--out", str(tmp_path / "r"),
               "--select", "action-fidelity"])


@pytest.fixture(scope="module")
def two_camera_probe_and_sets(make_paired_sets, tmp_path_factory):
    """LIBERO's shape: a policy that reads an agentview and a wrist camera, on sets of both."""
    from crt_bridge.vla.pixel_mt_policy import random_checkpoint

    policy = tmp_path_factory.mktemp("policy2") / "policy"
    random_checkpoint(policy, ["synthetic scene"], camera=["agentview", "wrist"], size=32, seed=0)
    sets = make_paired_sets(NOISE[1:], episodes=2, steps=3, size=32, camera=["agentview", "wrist"], state_dim=4)
    return PolicyProbe(str(policy)), sets


def test_a_two_camera_policy_is_shown_each_steps_two_restored_frames_at_once(two_camera_probe_and_sets):
    probe, sets = two_camera_probe_and_sets
    seen: list[list[str]] = []
    first_action = probe.actor.first_action

    def recording(task, instruction, images, state):
        seen.append(sorted(images))
        return first_action(task, instruction, images, state)

    probe.actor.first_action = recording
    try:
        results = evaluate([str(s) for s in sets], {"identity": BASELINES["identity"]}, limit=None, split="all",
                           probe=probe)
    finally:
        probe.actor.first_action = first_action
    # 2 episodes x 3 steps, each step both cameras: PSNR over 12 frames, fidelity over 6 steps.
    clean = results[CLEAN_ROW]["identity"]
    assert (clean["n"], clean["steps"], clean["action_fidelity"]) == (12, 6, 0.0)
    assert seen and all(cameras == ["agentview", "wrist"] for cameras in seen)
    moved = [results[spec]["identity"]["action_fidelity"] for spec in NOISE[1:]]
    assert 0 < moved[0] < moved[1], moved
    assert f"| {CLEAN_ROW} | 6 | **0.000** |" in fidelity_markdown(results, ["identity"])


def test_a_two_camera_policy_on_one_camera_frames_is_refused_naming_the_camera(two_camera_probe_and_sets,
                                                                                make_paired_sets):
    probe, _ = two_camera_probe_and_sets
    (one,) = make_paired_sets(["gaussian-noise:0.2"], episodes=1, steps=2, size=32, camera="agentview",
                              state_dim=4)
    with pytest.raises(ValueError, match="wants camera 'wrist'"):
        evaluate([str(one)], {"identity": BASELINES["identity"]}, limit=None, split="all", probe=probe)


def test_task_filter_keeps_only_the_named_tasks_and_refuses_an_absent_one(two_camera_probe_and_sets):
    _, sets = two_camera_probe_and_sets
    kept = evaluate([str(sets[0])], {"identity": BASELINES["identity"]}, limit=None, split="all",
                    tasks=["synthetic/scenes"])
    assert kept["gaussian-noise:0.2"]["identity"]["n"] == 12
    with pytest.raises(ValueError, match="no frames of task"):
        evaluate([str(sets[0])], {"identity": BASELINES["identity"]}, limit=None, split="all",
                 tasks=["libero_10/7"])
