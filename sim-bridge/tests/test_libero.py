"""LIBERO-10 smoke test: one task, its init state, a few steps published, both cameras at size."""

from __future__ import annotations

import numpy as np

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, open_session
from crt_bridge.bus.frames import frame_images
from crt_bridge.sim.bridge import Bridge, BridgeConfig

SIZE = 96


def test_libero_10_task_publishes_both_cameras_from_its_init_state(gl, port):
    from crt_bridge.data.recorders import WorkspaceSweep
    from crt_bridge.sim.libero import LiberoSim

    sim = LiberoSim("0", seed=0, width=SIZE, height=SIZE)
    session = open_session(port=port)
    try:
        assert sim.task == "libero_10/0" and "basket" in sim.instruction
        assert sim.num_init_states >= 10
        first = sim.reset(2)
        assert sim.init_state_index == 2
        # The init state is the suite's: reloading it gives the same scene.
        again = sim.reset(2)
        assert np.allclose(first.state, again.state, atol=1e-6)
        assert np.array_equal(first.images["agentview"], again.images["agentview"])
        # Two objects to put in the basket: two goal predicates, neither met where the scene starts.
        assert sim.goals_met() == (0, 2)

        tap = LatestSubscriber.frames(session, keys.CAM_RAW)
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = LatestSubscriber.actions(session, keys.ACTION)
        assert frames.wait_for_subscriber(10)
        # No policy answers: lockstep records a timeout per step and goes on with the zero action.
        config = BridgeConfig(action_timeout_s=0.05, max_steps=3)
        result = Bridge(sim, frames, actions, seed=0, config=config).run_episode(2)
        assert (result.steps, result.timeouts, result.task) == (3, 3, "libero_10/0")
        assert (result.goals_met, result.goals) == (0, 2)
        received = tap.recv(timeout=10)
        assert received is not None
        frame = received.message
        assert frame.task == "libero_10/0" and frame.instruction == sim.instruction and frame.episode == 2
        assert len(frame.state) == 9
        images = frame_images(frame)
        assert set(images) == {"agentview", "wrist"}
        for pixels in images.values():
            assert pixels.shape == (SIZE, SIZE, 3)
            assert pixels.std() > 5, "a blank image: the renderer produced nothing"

        # The scripted sweep moves the arm (what the LIBERO clean sets are made of).
        obs = sim.reset(0)
        start = obs.state[:3].copy()
        motion = WorkspaceSweep(seed=0, episode=0)
        for _ in range(8):
            obs = sim.step(motion.action(obs.state))
        assert np.linalg.norm(obs.state[:3] - start) > 0.01
    finally:
        sim.close()
        session.close()
