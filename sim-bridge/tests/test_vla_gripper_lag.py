"""``crt-vla-collect --gripper-lag``: after each flip of the expert's gripper command the executed
command keeps its old value for the drawn number of steps while the labels say the new one, the
expert waits meanwhile (its skill is not stepped), the draws are recorded, and a lag of 0 leaves a
rollout exactly as it was."""

from __future__ import annotations

import numpy as np
import pytest
from collect_fakes import CLOSE, OPEN, TASK, Script, Sim  # the tests' folder is on pytest's path

from crt_bridge.vla import collect
from crt_bridge.vla.collect import Labels, rollout


def run(lag: int, steps: int = 30, sigma: float = 0.0):
    sim, script = Sim(), Script()
    episode = rollout(sim, Labels(script.action, script.waiting), episode=0, sigma=sigma,
                      rng=np.random.default_rng(1), max_steps=steps, noisy_dims=6, gripper_lag=lag,
                      lag_rng=np.random.default_rng(5))
    return episode, np.stack(sim.executed), script


def test_the_executed_gripper_keeps_its_old_command_for_the_drawn_steps_after_each_flip():
    episode, executed, script = run(lag=6)
    draws_from = np.random.default_rng(5)
    draws = [int(draws_from.integers(0, 7)) for _ in range(2)]
    assert episode.gripper_lags == draws and min(draws) > 0  # this seed draws two real lags
    close_at = 3  # the expert's 3rd step is the flip to close
    # Its five close steps (the flip's frame the first) and the held frames after the flip's.
    open_at = close_at + 5 + draws[0] - 1
    labels = np.stack(episode.actions)[:, -1]
    expected_labels = np.full(30, OPEN)
    expected_labels[close_at:open_at] = CLOSE
    np.testing.assert_array_equal(labels, expected_labels)
    # Held back: the old command for the drawn steps from the flip on, then the expert's.
    expected_executed = expected_labels.copy()
    expected_executed[close_at:close_at + draws[0]] = OPEN
    expected_executed[open_at:open_at + draws[1]] = CLOSE
    np.testing.assert_array_equal(executed[:, -1], expected_executed)
    # The held frames asked the expert to wait: it was stepped once per frame less the held ones.
    assert script.waited == sum(draws) - 2  # the flip's own frame is the expert's step
    assert script.stepped == 30 - script.waited
    assert episode.steps == 30


def test_no_lag_is_the_rollout_as_it_was():
    episode, executed, script = run(lag=0, sigma=0.1)
    assert episode.gripper_lags == [] and script.waited == 0 and script.stepped == 30
    labels = np.stack(episode.actions)
    np.testing.assert_array_equal(executed[:, -1], labels[:, -1])
    # The arm's noise is the generator's own draws, in order: nothing else took from it.
    rng = np.random.default_rng(1)
    noise = np.stack([rng.normal(0.0, 0.1, size=6).astype(np.float32) for _ in range(30)])
    np.testing.assert_allclose(executed[:, :6], np.clip(labels[:, :6] + noise, -1, 1))


def test_a_lag_needs_an_expert_that_can_wait():
    with pytest.raises(ValueError, match="an expert that can wait"):
        rollout(Sim(), Labels(Script().action), episode=0, sigma=0.0, rng=np.random.default_rng(1), max_steps=5,
                noisy_dims=6, gripper_lag=3, lag_rng=np.random.default_rng(5))


def test_the_collector_refuses_a_lag_it_cannot_apply(tmp_path, capsys):
    out = tmp_path / "x"
    assert collect.main([str(out), "--format", "lerobot", "--task", "reach-v3", "--gripper-lag", "4"]) == 2
    assert "--gripper-lag is for LIBERO's --format lerobot collections" in capsys.readouterr().err
    assert collect.main([str(out), "--format", "lerobot", "--task", TASK, "--gripper-lag", "-1"]) == 2
    assert "0 or more; got -1" in capsys.readouterr().err
    assert not out.exists()


def test_the_libero_expert_waits_without_advancing_its_skill(gl):
    """The real expert, physics only: at its first flip (the grasp closes) it is asked to wait; its
    step count and phase stay, its label holds the hand with the new command, and then it goes on."""
    from crt_bridge.sim.expert import LiberoExperts
    from crt_bridge.sim.libero import LiberoSim

    sim = LiberoSim("5", seed=0, cameras=[], privileged_state=True)
    experts = LiberoExperts()
    try:
        with pytest.raises(ValueError, match="nothing to wait on"):
            experts.waiting("libero_10/5", np.zeros(9), 0, 0)
        obs = sim.reset(0)
        for step in range(200):
            action = experts.action("libero_10/5", obs.state, 0, step)
            if action[-1] == CLOSE:
                break
            obs = sim.step(action)
        else:
            pytest.fail("the expert never closed its gripper in 200 steps")
        expert = experts._expert
        steps, phase = expert.steps, expert.phase
        for _ in range(4):
            obs = sim.step(np.concatenate([action[:6], [OPEN]]))  # the collector holding the command back
            waited = experts.waiting("libero_10/5", obs.state, 0, step)
            assert waited[-1] == CLOSE and np.all(np.abs(waited[:3]) < 0.3)  # holding the grasp point
        assert (expert.steps, expert.phase) == (steps, phase)
        assert experts.action("libero_10/5", obs.state, 0, step + 5)[-1] == CLOSE
        assert expert.steps == steps + 1
    finally:
        sim.close()
