"""Meta-World simulator: seeding, cameras, the flip, and the expert driving it to success."""

from __future__ import annotations

import numpy as np
import pytest


def test_same_seed_same_episode_and_episodes_differ(gl):
    from crt_bridge.sim.metaworld import MetaWorldSim

    first = MetaWorldSim("reach-v3", seed=5, width=48, height=48)
    second = MetaWorldSim("reach-v3", seed=5, width=48, height=48)
    try:
        a, b = first.reset(3), second.reset(3)
        assert np.array_equal(a.state, b.state)
        assert np.array_equal(a.images["corner2"], b.images["corner2"])
        action = np.array([0.3, -0.2, 0.1, 1.0], dtype=np.float32)
        a, b = first.step(action), second.step(action)
        assert np.array_equal(a.images["corner2"], b.images["corner2"])
        goals = {tuple(first.reset(episode).state[-3:]) for episode in range(6)}
        assert len(goals) > 1, "every episode got the same goal: the episode id does not reach the task draw"
    finally:
        first.close()
        second.close()


def test_cameras_sizes_and_the_corner_flip(gl):
    from crt_bridge.sim.metaworld import FastRenderer, MetaWorldSim

    sim = MetaWorldSim("reach-v3", seed=0, width=80, height=60, cameras=["corner2", "topview"])
    try:
        obs = sim.reset(0)
        assert set(obs.images) == {"corner2", "topview"}
        for pixels in obs.images.values():
            assert pixels.shape == (60, 80, 3) and pixels.dtype == np.uint8
        raw = FastRenderer(sim._env.model, sim._env.data, 80, 60)
        raw_corner = raw._renderer
        raw_corner.update_scene(sim._env.data, camera="corner2")
        unflipped = raw_corner.render()
        raw.close()
        # Same scene, same settings apart from shadows: the published image is the raw one turned 180°.
        diff = np.abs(obs.images["corner2"].astype(int) - unflipped[::-1, ::-1].astype(int)).mean()
        assert diff < 12, diff
    finally:
        sim.close()


def test_bad_names_are_clear_errors(gl):
    from crt_bridge.sim import make_simulator, resolve_tasks

    with pytest.raises(ValueError, match="unknown Meta-World task"):
        make_simulator("metaworld/reach-v9", seed=0, width=32, height=32)
    with pytest.raises(ValueError, match="unknown camera"):
        make_simulator("metaworld/reach-v3", seed=0, width=32, height=32, cameras=["nope"])
    with pytest.raises(ValueError, match="unknown task"):
        make_simulator("atari/pong", seed=0, width=32, height=32)
    assert resolve_tasks(["reach-v3"], None) == ["metaworld/reach-v3"]
    assert len(resolve_tasks([], "mt50")) == 50


def test_expert_reaches_success_in_process(gl):
    from crt_bridge.data.recorders import expert_episode
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim

    sim = MetaWorldSim("button-press-topdown-v3", seed=1, width=32, height=32)
    try:
        episode = expert_episode(sim, MetaWorldExpert(), 0, max_steps=300)
    finally:
        sim.close()
    assert episode.success
    with pytest.raises(ValueError, match="no scripted expert"):
        MetaWorldExpert().action("libero_10/0", np.zeros(39))
