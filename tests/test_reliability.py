"""Killing and restarting crt-node under a running stream: the consumer falls back, and the
restored stream comes back by itself."""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.tools.probe import synthetic_frame
from crt_bridge.vla.failover import FALLBACK, HOLD, FailoverFrames

WARM_UP_EPISODE = 999
FIXTURE = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures" / "invert-fixed32.onnx"


def start_crt_node(spawn, rust_bin, port):
    return spawn(
        rust_bin("crt-node"),
        "--model",
        str(FIXTURE),
        "--input",
        "test/corrupted",
        "--output",
        "test/restored",
        "--zenoh-port",
        str(port),
    )


def wait_until_restoring(session, corrupted: HopPublisher, node, timeout: float = 30.0) -> None:
    """Until a frame has gone through crt-node and back to this session: both routes (ours to
    the node, the node's to us) exist. Health answering is not enough, and our own fallback
    subscriber already matches the corrupted key. The warm-up frames are of an episode the
    tests never ask for, so the failover skips them."""
    restored = LatestSubscriber.frames(session, "test/restored")
    deadline = time.monotonic() + timeout
    try:
        for attempt in itertools.count():
            assert node.poll() is None, f"crt-node exited: {node.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, f"no frame came back through crt-node in {timeout:.0f} s"
            corrupted.publish(synthetic_frame(attempt, 32, 32, ["corner2"], episode=WARM_UP_EPISODE), now_unix_ns())
            if restored.recv(timeout=0.5) is not None:
                return
    finally:
        restored.undeclare()


def step_through(publisher, frames: FailoverFrames, episode: int, steps: range, timeout: float = 5.0):
    """Publishes each step's corrupted frame and takes what the failover gives for it."""
    sources = []
    for step in steps:
        publisher.publish(synthetic_frame(step, 32, 32, ["corner2"], episode=episode), now_unix_ns())
        received = frames.recv(episode, step, timeout=timeout)
        assert received is not None, f"no frame at all for step {step}"
        restored = received.message.HasField("restoration")
        sources.append("restored" if restored else "corrupted")
    return sources


def failover_rig(session, *, primary_timeout: float, policy: str):
    """The simulator side (publishing corrupted frames) and a consumer preferring restored ones."""
    corrupted = HopPublisher(session, "test/corrupted", "sim")
    frames = FailoverFrames(
        LatestSubscriber.frames(session, "test/restored"),
        LatestSubscriber.frames(session, "test/corrupted"),
        primary_timeout=primary_timeout,
        policy=policy,
    )
    return corrupted, frames


def test_crt_node_dies_the_consumer_falls_back_and_the_node_rejoins(port, rust_bin, spawn):
    node = start_crt_node(spawn, rust_bin, port)
    session = open_session(port=port)
    try:
        corrupted, frames = failover_rig(session, primary_timeout=0.5, policy=FALLBACK)
        wait_until_restoring(session, corrupted, node)
        # Healthy: every step restored.
        assert step_through(corrupted, frames, 0, range(0, 5), timeout=20) == ["restored"] * 5

        node.kill()
        node.wait(timeout=10)
        # Dead: the consumer notices and takes the corrupted frame of each step.
        assert step_through(corrupted, frames, 0, range(5, 10)) == ["corrupted"] * 5
        assert [event.what for event in frames.stats.events] == ["primary-lost"]
        assert frames.stats.events[0].step == 5

        restarted_at = time.monotonic()
        start_crt_node(spawn, rust_bin, port)
        step = 10
        while True:
            sources = step_through(corrupted, frames, 0, range(step, step + 1))
            if sources == ["restored"]:
                break
            step += 1
            assert time.monotonic() - restarted_at < 30, "crt-node never rejoined"
        rejoin_s = time.monotonic() - restarted_at
        print(f"crt-node restored frames again {rejoin_s:.2f} s after its restart", file=sys.stderr)
        assert [event.what for event in frames.stats.events] == ["primary-lost", "primary-back"]
        assert frames.stats.fallback_frames == step - 5
    finally:
        session.close()


def test_hold_waits_for_the_restored_frame_instead(port, rust_bin, spawn):
    session = open_session(port=port)
    try:
        corrupted, frames = failover_rig(session, primary_timeout=0.3, policy=HOLD)
        # No crt-node yet: holding means no frame, not a corrupted one.
        corrupted.publish(synthetic_frame(0, 32, 32, ["corner2"]), now_unix_ns())
        assert frames.recv(0, 0, timeout=1.0) is None
        wait_until_restoring(session, corrupted, start_crt_node(spawn, rust_bin, port))
        assert step_through(corrupted, frames, 0, range(1, 3), timeout=20) == ["restored"] * 2
        assert frames.stats.fallback_frames == 0
    finally:
        session.close()
