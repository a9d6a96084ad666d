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
