"""``crt-vla-collect --drift``: the executed hand's x and y get a bias held for stretches, gaps
between, the labels stay the expert's, the stretches are recorded, its generator is its own, and a
drift of 0 leaves a rollout exactly as it was."""

from __future__ import annotations

import numpy as np
import pytest
from collect_fakes import TASK, Script, Sim

from crt_bridge.vla import collect
from crt_bridge.vla.collect import DRIFT_STEPS, Labels, drift_schedule, rollout


def run(drift: float, steps: int = 120, sigma: float = 0.1):
    sim, script = Sim(), Script()
    episode = rollout(sim, Labels(script.action, script.waiting), episode=0, sigma=sigma,
                      rng=np.random.default_rng(1), max_steps=steps, noisy_dims=6, drift=drift,
                      drift_rng=np.random.default_rng(9))
    return episode, np.stack(sim.executed)


def test_the_schedule_alternates_gaps_and_held_biases_of_ten_to_thirty_steps():
    bias, stretches = drift_schedule(0.25, 400, np.random.default_rng(3))
    assert bias.shape == (400, 2) and len(stretches) >= 5
    assert stretches[0][0] >= DRIFT_STEPS[0]  # a gap first: the start of an episode is the expert's own
    for (start, steps, bx, by), following in zip(stretches, [*stretches[1:], None], strict=True):
        assert DRIFT_STEPS[0] <= steps <= DRIFT_STEPS[1] or start + steps == 400
        np.testing.assert_allclose(bias[start:start + steps], np.tile([bx, by], (steps, 1)), atol=1e-4)
        assert max(abs(bx), abs(by)) <= 0.5  # clipped to twice the scale
        if following is not None:  # the gap between two stretches
            gap = following[0] - (start + steps)
            assert DRIFT_STEPS[0] <= gap <= DRIFT_STEPS[1]
            assert not bias[start + steps:following[0]].any()
    held = np.concatenate([np.arange(s, s + n) for s, n, _, _ in stretches])
    assert not np.delete(bias, held, axis=0).any()  # nothing outside the stretches
    again, _ = drift_schedule(0.25, 400, np.random.default_rng(3))
    np.testing.assert_array_equal(bias, again)  # replayable from its seed


def test_the_executed_hand_carries_the_bias_and_the_labels_stay_the_experts():
    drifted, executed = run(drift=0.25)
    plain, executed_plain = run(drift=0.0)
    bias, stretches = drift_schedule(0.25, 120, np.random.default_rng(9))
    assert drifted.drifts == stretches and any(abs(b) > 0.05 for s in stretches for b in s[2:])
    np.testing.assert_array_equal(np.stack(drifted.actions), np.stack(plain.actions))  # the labels
    # x and y: the arm's noise as before, plus the bias; the rest untouched (the arm's generator is
    # not drawn from by the drift).
    np.testing.assert_allclose(executed[:, :2], np.clip(executed_plain[:, :2] + bias, -1, 1),
                               atol=1e-6)
    np.testing.assert_array_equal(executed[:, 2:], executed_plain[:, 2:])


def test_no_drift_is_the_rollout_as_it_was():
    episode, executed = run(drift=0.0, sigma=0.1)
    assert episode.drifts == []
    labels = np.stack(episode.actions)
    rng = np.random.default_rng(1)
    noise = np.stack([rng.normal(0.0, 0.1, size=6).astype(np.float32) for _ in range(120)])
    np.testing.assert_allclose(executed[:, :6], np.clip(labels[:, :6] + noise, -1, 1))
    np.testing.assert_array_equal(executed[:, -1], labels[:, -1])


def test_a_drift_needs_its_generator():
    with pytest.raises(ValueError, match="a generator for its biases"):
        rollout(Sim(), Labels(Script().action), episode=0, sigma=0.0, rng=np.random.default_rng(1), max_steps=5,
                noisy_dims=6, drift=0.25)


def test_the_collector_refuses_a_drift_it_cannot_apply(tmp_path, capsys):
    out = tmp_path / "x"
    assert collect.main([str(out), "--format", "lerobot", "--task", "reach-v3", "--drift", "0.2"]) == 2
    assert "--drift is for LIBERO's --format lerobot collections" in capsys.readouterr().err
    for bad in ("-0.1", "0.6", "nan"):
        assert collect.main([str(out), "--format", "lerobot", "--task", TASK, "--drift", bad]) == 2
        assert f"0 to 0.5 (5 cm off); got {float(bad)}" in capsys.readouterr().err
    assert not out.exists()


def test_an_episode_that_ends_early_keeps_only_the_stretches_it_reached():
    class EndsAt40(Sim):
        def step(self, action):
            obs = super().step(action)
            obs.success = len(self.executed) == 40
            return obs

    sim, script = EndsAt40(), Script()
    episode = rollout(sim, Labels(script.action, script.waiting), episode=0, sigma=0.0, rng=np.random.default_rng(1),
                      max_steps=400, noisy_dims=6, drift=0.25, drift_rng=np.random.default_rng(9))
    _, planned = drift_schedule(0.25, 400, np.random.default_rng(9))
    assert episode.steps == 40 and episode.success
    assert episode.drifts == [s for s in planned if s[0] < 40] and len(episode.drifts) < len(planned)
