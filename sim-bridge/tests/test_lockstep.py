"""The bridge loop over the bus: sim -> robot/cam/raw -> expert -> robot/action -> sim."""

from __future__ import annotations

import json
import time

import pytest

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, open_session
from crt_bridge.sim.bridge import Bridge, BridgeConfig


def test_lockstep_episode_with_the_expert_across_the_bus_ends_in_success(gl, port, spawn, tmp_path, console_script):
    expert = spawn(console_script("crt-expert"), "--zenoh-port", str(port), "--idle-timeout-s", "30")
    results = tmp_path / "results.jsonl"
    sim = spawn(
        console_script("crt-sim"),
        *("--task", "reach-v3", "--episodes", "2", "--seed", "3", "--width", "64", "--height", "64"),
        *("--action-timeout-s", "10", "--zenoh-port", str(port), "--results", str(results)),
    )
    _, err = sim.communicate(timeout=240)
    assert sim.returncode == 0, err
    lines = [json.loads(line) for line in results.read_text().splitlines()]
    assert [line["episode"] for line in lines] == [0, 1]
    for line in lines:
        assert line["task"] == "metaworld/reach-v3" and line["seed"] == 3
        assert line["success"] is True and line["ended_by"] == "success", line
        assert line["timeouts"] == 0 and 0 < line["steps"] < 500
    expert.kill()


class _Tap:
    """A frame subscriber standing in for a policy that never answers."""

    def __init__(self, session):
        self.sub = LatestSubscriber.frames(session, keys.CAM_RAW)


@pytest.mark.parametrize("on_timeout", ["continue", "end"])
def test_a_missing_action_is_a_recorded_timeout_not_a_hang(gl, port, on_timeout):
    from crt_bridge.sim.metaworld import MetaWorldSim

    session = open_session(port=port)
    sim = MetaWorldSim("reach-v3", seed=0, width=32, height=32)
    try:
        tap = _Tap(session)
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = LatestSubscriber.actions(session, keys.ACTION)
        assert frames.wait_for_subscriber(10)
        config = BridgeConfig(action_timeout_s=0.2, on_timeout=on_timeout, max_steps=4)
        started = time.monotonic()
        result = Bridge(sim, frames, actions, seed=0, config=config).run_episode(0)
        assert time.monotonic() - started < 5
        received = tap.sub.recv(timeout=5)
        assert received is not None and received.message.hops[-1].node == "sim-bridge"
    finally:
        sim.close()
        session.close()
    if on_timeout == "continue":
        assert (result.steps, result.timeouts, result.ended_by) == (4, 4, "max_steps")
    else:
        assert (result.steps, result.timeouts, result.ended_by) == (0, 1, "timeout")
    assert result.success is False


def test_frames_carry_ids_state_instruction_and_hop(gl, port):
    """What a policy sees on robot/cam/raw for one lockstep step, answered by hand."""
    import threading

    import numpy as np

    from crt_bridge.bus.frames import frame_images
    from crt_bridge.bus.wire import Action
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim

    session = open_session(port=port)
    sim = MetaWorldSim("reach-v3", seed=9, width=40, height=40, cameras=["corner2", "corner3"])
    try:
        tap = LatestSubscriber.frames(session, keys.CAM_RAW)
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions_in = LatestSubscriber.actions(session, keys.ACTION)
        actions_out = HopPublisher(session, keys.ACTION, "test-policy")
        assert frames.wait_for_subscriber(10) and actions_out.wait_for_subscriber(10)
        bridge = Bridge(sim, frames, actions_in, seed=9, config=BridgeConfig(action_timeout_s=5, max_steps=1))
        seen = {}

        def policy():  # answers one frame, as a VLA node would
            received = tap.recv(timeout=10)
            if received is None:
                return
            seen["frame"] = received.message
            action = Action(episode=received.message.episode, step=received.message.step)
            state = np.array(received.message.state)
            action.action.extend(MetaWorldExpert().action(received.message.task, state).tolist())
            actions_out.publish(action, received.recv_unix_ns)

        # The simulator renders with a GL context bound to this thread: the policy gets the other one.
        thread = threading.Thread(target=policy)
        thread.start()
        result = bridge.run_episode(7)
        thread.join(timeout=10)
        frame = seen["frame"]
        assert (frame.episode, frame.step, frame.seed) == (7, 0, 9)
        assert frame.task == "metaworld/reach-v3" and frame.instruction == "reach"
        assert len(frame.state) == 39
        images = frame_images(frame)
        assert set(images) == {"corner2", "corner3"} and images["corner2"].shape == (40, 40, 3)
        hop = frame.hops[0]
        assert hop.node == "sim-bridge" and 0 < hop.recv_unix_ns <= hop.send_unix_ns
        assert result.steps == 1 and result.timeouts == 0 and result.stale_actions == 0
    finally:
        sim.close()
        session.close()


def test_warm_up_returns_once_a_frame_came_back_and_fails_clearly_when_none_does(gl, port, console_script, spawn):
    """The warm-up before a condition: frames of a reserved episode until an action comes back."""
    from crt_bridge.sim.metaworld import MetaWorldSim

    session = open_session(port=port)
    sim = MetaWorldSim("reach-v3", seed=0, width=32, height=32)
    try:
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = LatestSubscriber.actions(session, keys.ACTION)
        bridge = Bridge(sim, frames, actions, seed=0, config=BridgeConfig())
        with pytest.raises(TimeoutError, match="no action came back"):
            bridge.warm_up(patience=1.0, retry_s=0.2)
        spawn(console_script("crt-expert"), "--zenoh-port", str(port))
        assert bridge.warm_up(patience=60) >= 1
        # The next episode is a real one: its first frame is answered, no timeout.
        result = bridge.run_episode(0)
        assert result.timeouts == 0 and result.steps > 0
    finally:
        sim.close()
        session.close()


@pytest.mark.parametrize("slow_sim", [False, True])
def test_real_time_counts_missed_periods_and_the_age_of_what_it_applies(gl, port, slow_sim):
    """A policy that answers every frame, and one stale answer from another episode: the bridge
    applies only this episode's actions, says how old they were, and counts the ticks a simulator
    slower than the rate made it miss."""
    import threading

    from crt_bridge.bus.wire import Action
    from crt_bridge.sim.metaworld import MetaWorldSim

    session = open_session(port=port)
    sim = MetaWorldSim("reach-v3", seed=0, width=32, height=32)
    if slow_sim:
        step = sim.step
        sim.step = lambda action: (time.sleep(0.12), step(action))[1]  # 2.4 periods of 50 ms
    try:
        tap = LatestSubscriber.frames(session, keys.CAM_RAW)
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions_in = LatestSubscriber.actions(session, keys.ACTION)
        actions_out = HopPublisher(session, keys.ACTION, "test-policy")
        assert frames.wait_for_subscriber(10) and actions_out.wait_for_subscriber(10)
        config = BridgeConfig(mode="realtime", rate_hz=20, max_steps=12, end_on_success=False)
        bridge = Bridge(sim, frames, actions_in, seed=0, config=config)
        done = threading.Event()

        def policy():
            answered_stale = False
            while not done.is_set():
                received = tap.recv(timeout=0.5)
                if received is None:
                    continue
                if not answered_stale:  # the first frame gets only an answer meant for another episode
                    stale = Action(episode=received.message.episode + 1, step=received.message.step)
                    stale.action.extend([0.0, 0.0, 0.0, 0.0])
                    actions_out.publish(stale, received.recv_unix_ns)
                    answered_stale = True
                    continue
                action = Action(episode=received.message.episode, step=received.message.step)
                action.action.extend([0.1, 0.0, 0.0, 0.0])
                actions_out.publish(action, received.recv_unix_ns)

        thread = threading.Thread(target=policy)
        thread.start()
        try:
            result = bridge.run_episode(3)
        finally:
            done.set()
            thread.join(timeout=10)
    finally:
        sim.close()
        session.close()
    assert result.mode == "realtime" and result.steps == 12
    assert result.stale_actions >= 1 and result.timeouts >= 1, "the other episode's action was applied"
    assert result.action_age_steps_p50 is not None and 0 <= result.action_age_steps_p50 <= result.action_age_steps_max
    assert 0 <= result.action_age_ms_p50 <= result.action_age_ms_max < 1000
    if slow_sim:
        assert result.late_ticks >= 10, result  # every tick after the first waits on a slow step
    else:
        assert result.late_ticks < 12, result
