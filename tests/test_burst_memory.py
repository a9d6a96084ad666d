"""Burst producer, slow consumer: crt-node's memory stays bounded and every frame is accounted for.

A burst of 120 two-camera 480x480 frames (~166 MB of pixels) is published as fast as the
transport takes them (congestion control BLOCK) at a crt-node that needs far longer per frame
than the burst leaves it. Latest-only means the node holds at most the frame it works on and the
newest one waiting, so its peak RSS (VmHWM, reset just before the burst) may grow by a few frames,
never by the burst; the counters must add up exactly: every frame sent arrived, and each one was
restored or counted dropped. The newest frame is always the last one restored.

The bus-level drop counts are in services/bus/tests/loopback.rs and crt-node's own tests; this
adds the memory bound on a real node process.
"""

from __future__ import annotations

import time
from pathlib import Path

from conditions import health_until, settled, until
from procmem import status_kib

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.wire import NodeHealth
from crt_bridge.tools.probe import synthetic_frame

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"
BURST = 120
SIDE = 480
CAMERAS = ["agentview", "wrist"]
FRAME_MIB = SIDE * SIDE * 3 * len(CAMERAS) / 2**20
# Generous for what latest-only holds (a frame in work, one pending, Zenoh's reassembly buffer,
# allocator slack) and far below the burst (BURST * FRAME_MIB ≈ 158 MiB).
GROWTH_LIMIT_MIB = 24 * FRAME_MIB


def reset_peak(pid: int) -> bool:
    """Resets VmHWM to the current RSS (Linux: write 5 to clear_refs)."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def test_a_burst_at_a_slow_crt_node_keeps_memory_bounded_and_drops_exactly(port, rust_bin, spawn):
    node = spawn(rust_bin("crt-node"), "--model", str(FIXTURES / "identity-dynamic.onnx"), "--zenoh-port", str(port))
    session = open_session(port=port)
    publisher = HopPublisher(session, "robot/cam/corrupted", "sim")
    restored = LatestSubscriber.frames(session, "robot/cam/restored")
    frames = [synthetic_frame(step, SIDE, SIDE, CAMERAS) for step in range(4)]

    # Once crt-node's subscriber matches, every frame published reaches it (counted exactly below).
    assert publisher.wait_for_subscriber(30), "crt-node never subscribed to robot/cam/corrupted"
    # Warm up at the burst's size, so buffers of that size exist before the baseline.
    deadline = time.monotonic() + 60
    warm = published = 0
    while warm < 3:
        assert node.poll() is None, f"crt-node exited: {node.stderr.read()[-2000:]}"
        assert time.monotonic() < deadline, "crt-node never restored a warm-up frame"
        frame = frames[warm % len(frames)]
        frame.step = 10_000 + published
        del frame.hops[:]
        publisher.publish(frame, now_unix_ns())
        published += 1
        if restored.recv(timeout=2.0) is not None:
            warm += 1
    # A try that timed out may still be in the node or on its way to us: take stock only once
    # every warm-up frame is accounted for at the node and every one it sent has reached us.
    before = health_until(
        session,
        lambda h: h.messages.arrived == published == settled(h.messages),
        f"all {published} warm-up frames settled",
        60,
        process=node,
    ).messages
    until(lambda: restored.stats.arrived == before.out, "every warm-up output to arrive", 30, lambda: restored.stats)
    restored_before = restored.stats.arrived
    baseline_kib = status_kib(node.pid)
    peak_is_reset = reset_peak(node.pid)

    started = time.monotonic()
    for step in range(BURST):
        frame = frames[step % len(frames)]
        frame.step = step
        del frame.hops[:]
        publisher.publish(frame, now_unix_ns())
    burst_s = time.monotonic() - started

    def burst_settled(h: NodeHealth) -> bool:
        return h.messages.arrived - before.arrived == BURST == settled(h.messages) - settled(before)

    frames_now = health_until(session, burst_settled, f"the {BURST}-frame burst settled", 60, process=node).messages
    peak_kib = status_kib(node.pid, "VmHWM" if peak_is_reset else "VmRSS")
    # The node counts a frame before it sends it: wait for what it sent to arrive.
    sent = frames_now.out - before.out
    def all_arrived() -> bool:
        return restored.stats.arrived - restored_before >= sent

    until(all_arrived, f"{sent} restored frames to arrive", 30, lambda: restored.stats)

    out = frames_now.out - before.out
    dropped = frames_now.dropped - before.dropped
    growth_mib = (peak_kib - baseline_kib) / 1024
    print(
        f"burst of {BURST} x {FRAME_MIB:.2f} MiB in {burst_s:.2f} s: {out} restored, {dropped} dropped; "
        f"RSS {baseline_kib / 1024:.1f} MiB, peak {peak_kib / 1024:.1f} MiB "
        f"(+{growth_mib:.1f}, limit {GROWTH_LIMIT_MIB:.0f})"
    )
    assert frames_now.rejected == before.rejected
    assert dropped > 0, "the burst never outran the node: the test proves nothing"
    assert out + dropped == BURST
    assert restored.stats.arrived - restored_before == out, "restored frames lost between crt-node and us"
    assert growth_mib < GROWTH_LIMIT_MIB, f"crt-node grew {growth_mib:.1f} MiB in a {BURST}-frame burst"
    steps = []
    while not steps or steps[-1] != BURST - 1:
        received = restored.recv(timeout=10)
        assert received is not None, f"the newest frame ({BURST - 1}) was not the last one restored: {steps}"
        steps.append(received.message.step)
    assert steps == sorted(steps), f"restored out of order: {steps}"
