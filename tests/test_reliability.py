"""Killing and restarting crt-node under crt-vla: with ``--on-restorer-loss fallback`` the loss is
noticed from the steps themselves, the policy acts on corrupted frames meanwhile (and its record
and health say so), and restored frames come back after the restart; ``hold`` acts on nothing for
the steps crt-node misses; ``stop`` stops the node with the reason.

The test is the rest of the graph: it publishes each step's frame on ``robot/cam/corrupted`` as
corrupt-node would, and takes the actions. It holds the loopback rendezvous, so crt-node can die and
come back without taking the bus with it.
"""

from __future__ import annotations

import itertools
import json
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from conditions import health, health_until, holds_within, until

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import build_frame
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_action
from crt_bridge.vla.failover import BACK, FALLBACK, HOLD, LOST, STOP, STOPPED

WARM_UP_EPISODE = 999
FIXTURE = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures" / "invert-fixed32.onnx"
# crt-vla's --frame-period-ms here: a restored frame is missing 2 periods (1 s) after its corrupted
# frame, far more than this fixture's restore takes even on a loaded machine.
PERIOD_MS = 500
DEADLINE_MS = 2 * PERIOD_MS


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    out = tmp_path_factory.mktemp("policy")
    random_checkpoint(out, size=32, seed=3)
    return out


def start_crt_node(spawn, rust_bin, port):
    return spawn(rust_bin("crt-node"), "--model", str(FIXTURE), "--zenoh-port", str(port))


def start_vla(spawn, port: int, policy: Path, record: Path, on_loss: str, period_ms: int = PERIOD_MS):
    return spawn(sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(policy),
                 "--on-restorer-loss", on_loss, "--frame-period-ms", str(period_ms), "--record", str(record),
                 "--zenoh-port", str(port))


class Loop:
    """corrupt-node's output and the simulator's action input, played by the test."""

    def __init__(self, session):
        self.frames = HopPublisher(session, keys.CAM_CORRUPTED, "corrupt-node")
        self._actions: deque[tuple[int, int, list[str]]] = deque(maxlen=10_000)
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(keys.ACTION, self._on_action)

    def _on_action(self, sample) -> None:
        try:
            action = decode_action(sample.payload.to_bytes(), DEFAULT_LIMITS)
        except Rejection:
            return
        with self._lock:
            self._actions.append((action.episode, action.step, [hop.node for hop in action.hops]))

    def actions(self, episode: int) -> dict[int, str]:
        """step -> "restored" or "corrupted" (whether the frame it came from passed crt-node)."""
        with self._lock:
            seen = list(self._actions)
        return {step: "restored" if "crt-node" in hops else "corrupted" for e, step, hops in seen if e == episode}

    def publish(self, episode: int, step: int) -> None:
        rng = np.random.default_rng(step)
        frame = build_frame(task="metaworld/reach-v3", instruction="reach", episode=episode, step=step, seed=0,
                            images={"corner2": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)},
                            state=rng.normal(size=39).astype(np.float32))
        self.frames.publish(frame, now_unix_ns())

    def step(self, episode: int, step: int, patience: float = 30.0) -> str:
        """Publishes the step's frame and waits for its action; returns where it came from."""
        self.publish(episode, step)
        return until(lambda: self.actions(episode).get(step), f"the action of episode {episode} step {step}",
                     patience, seen=lambda: sorted(self.actions(episode).items())[-5:])

    def warm_up(self, vla, patience: float = 120.0) -> None:
        """Until an action computed from a restored frame has come back: every route of the loop
        exists. A new frame every half second (one may meet a route not yet made); the episode is
        one the tests never use, so what the failover did meanwhile is the warm-up's."""
        deadline = time.monotonic() + patience
        for step in itertools.count():
            assert vla.poll() is None, f"crt-vla exited ({vla.returncode}) in the warm-up: {vla.stderr.read()[-3000:]}"
            assert time.monotonic() < deadline, f"no restored action in {patience:.0f} s of warm-up"
            self.publish(WARM_UP_EPISODE, step)
            if holds_within(lambda: "restored" in self.actions(WARM_UP_EPISODE).values(), 0.5):
                return


def wait_until_restoring(session, loop: Loop, node, patience: float = 30.0) -> None:
    """Until a frame of ours has gone through crt-node and back to us."""
    restored = LatestSubscriber.frames(session, keys.CAM_RESTORED)
    deadline = time.monotonic() + patience
    try:
        for attempt in itertools.count():
            assert node.poll() is None, f"crt-node exited: {node.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, f"no frame came back through crt-node in {patience:.0f} s"
            loop.publish(WARM_UP_EPISODE, attempt)
            if restored.recv(timeout=0.5) is not None:
                return
    finally:
        restored.undeclare()


def counts(session) -> dict[str, int]:
    settings = health(session, "crt-vla").settings
    return {name: int(settings[name]) for name in ("restorer_losses", "restorer_returns", "fallback_frames")}


def record_of(path: Path, episode: int, last_step: int, patience: float = 30.0):
    """crt-vla's --record lines of ``episode`` (frames, events), once the frame line of ``last_step`` is in."""
    def read():
        lines = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
        lines = [line for line in lines if line["episode"] == episode]
        frames = {line["step"]: line for line in lines if "event" not in line}
        return (frames, [line for line in lines if "event" in line]) if last_step in frames else None

    return until(read, f"crt-vla's record of step {last_step}", patience)


def test_fallback_detects_a_killed_crt_node_acts_on_corrupted_frames_and_returns(tmp_path, port, rust_bin, spawn,
                                                                                  policy):
    record = tmp_path / "crt-vla.jsonl"
    session = open_session(port=port)
    try:
        loop = Loop(session)
        crt_node = start_crt_node(spawn, rust_bin, port)
        vla = start_vla(spawn, port, policy, record, FALLBACK)
        loop.warm_up(vla)
        before = counts(session)
        assert [loop.step(0, step) for step in range(3)] == ["restored"] * 3

        crt_node.kill()
        crt_node.wait(timeout=10)
        # Dead: step 3's restored frame never comes; its corrupted frame is acted on at the deadline,
        # and every step after that at once.
        assert [loop.step(0, step) for step in range(3, 6)] == ["corrupted"] * 3

        start_crt_node(spawn, rust_bin, port)
        step, restarted = 6, time.monotonic()
        while loop.step(0, step) == "corrupted":  # every step answered: none is lost while it restarts
            step += 1
            assert time.monotonic() - restarted < 60, "restored frames never came back after the restart"
        first_restored = step
        assert [loop.step(0, s) for s in range(step + 1, step + 4)] == ["restored"] * 3
        last = step + 3
        assert loop.actions(0) == {s: "restored" if s < 3 or s >= first_restored else "corrupted"
                                   for s in range(last + 1)}

        # The record says, step by step, what each action came from, and when the restorer went and came back.
        frames, events = record_of(record, 0, last)
        assert {s: line["acted_on"] for s, line in frames.items()} == {
            s: keys.CAM_RESTORED if s < 3 or s >= first_restored else keys.CAM_CORRUPTED for s in range(last + 1)}
        assert [event["event"] for event in events] == [LOST, BACK]
        lost, back = events
        assert lost["step"] == 3 and lost["on_restorer_loss"] == FALLBACK
        # Noticed at the deadline, two frame periods after step 3's corrupted frame (plus the wake-up).
        assert DEADLINE_MS <= lost["waited_ms"] < DEADLINE_MS + 1000, lost
        assert 6 <= back["step"] < first_restored, back
        # So do its health counters.
        after = counts(session)
        unrestored = first_restored - 3
        assert after == {"restorer_losses": before["restorer_losses"] + 1,
                         "restorer_returns": before["restorer_returns"] + 1,
                         "fallback_frames": before["fallback_frames"] + unrestored}
        print(f"restored frames again {time.monotonic() - restarted:.2f} s after the restart, "
              f"{unrestored} steps on corrupted frames", file=sys.stderr)
    finally:
        session.close()


def test_hold_acts_on_nothing_for_the_steps_crt_node_misses(tmp_path, port, rust_bin, spawn, policy):
    record = tmp_path / "crt-vla.jsonl"
    session = open_session(port=port)
    try:
        loop = Loop(session)
        crt_node = start_crt_node(spawn, rust_bin, port)
        vla = start_vla(spawn, port, policy, record, HOLD)
        loop.warm_up(vla)
        before = counts(session)
        assert [loop.step(0, step) for step in range(3)] == ["restored"] * 3

        crt_node.kill()
        crt_node.wait(timeout=10)
        loop.publish(0, 3)
        health_until(session, lambda r: int(r.settings["restorer_losses"]) == before["restorer_losses"] + 1,
                     "crt-vla to notice the missing restored frame of step 3", 30, node="crt-vla", process=vla)
        loop.publish(0, 4)

        # After the restart, new steps until one is answered: the first restored frame to arrive.
        start_crt_node(spawn, rust_bin, port)
        restarted = time.monotonic()
        for step in itertools.count(5):
            assert time.monotonic() - restarted < 60, "restored frames never came back after the restart"
            loop.publish(0, step)
            if holds_within(lambda: set(loop.actions(0)) - {0, 1, 2}, 2.0):
                break
        answered = loop.actions(0)
        first = min(set(answered) - {0, 1, 2})
        # crt-vla publishes in order, so an action of step 3 or 4 would have come before this one.
        assert 3 not in answered and 4 not in answered and first >= 5
        assert set(answered.values()) == {"restored"}, answered

        frames, events = record_of(record, 0, first)
        assert sorted(frames) == [0, 1, 2, first]
        assert {line["acted_on"] for line in frames.values()} == {keys.CAM_RESTORED}
        assert [(event["event"], event["step"]) for event in events] == [(LOST, 3), (BACK, first)]
        after = counts(session)
        assert after["fallback_frames"] == before["fallback_frames"]
        assert after["restorer_returns"] == before["restorer_returns"] + 1
    finally:
        session.close()


def test_stop_stops_the_node_and_says_why(tmp_path, port, rust_bin, spawn, policy):
    record = tmp_path / "crt-vla.jsonl"
    session = open_session(port=port)
    try:
        loop = Loop(session)
        crt_node = start_crt_node(spawn, rust_bin, port)
        # crt-node first, so the warm-up does not meet a restorer that is not there yet; and a
        # longer deadline, in case crt-vla's own route to crt-node takes a while: a loss stops it.
        wait_until_restoring(session, loop, crt_node)
        vla = start_vla(spawn, port, policy, record, STOP, period_ms=2000)
        loop.warm_up(vla)
        assert [loop.step(0, step) for step in range(3)] == ["restored"] * 3

        crt_node.kill()
        crt_node.wait(timeout=10)
        loop.publish(0, 3)
        _, stderr = vla.communicate(timeout=60)
        assert vla.returncode == 3, stderr[-3000:]
        assert "crt-vla: stopped: restorer lost at episode 0 step 3" in stderr
        frames, events = record_of(record, 0, 2)
        assert sorted(frames) == [0, 1, 2], "no action after the loss"
        assert [(event["event"], event["step"]) for event in events] == [(LOST, 3), (STOPPED, 3)]
        assert 3 not in loop.actions(0)
    finally:
        session.close()
