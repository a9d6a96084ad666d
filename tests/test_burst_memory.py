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

import json
import time
from pathlib import Path

from procmem import status_kib

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.probe import synthetic_frame

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"
BURST = 120
SIDE = 480
CAMERAS = ["agentview", "wrist"]
FRAME_MIB = SIDE * SIDE * 3 * len(CAMERAS) / 2**20
# Generous for what latest-only holds (a frame in work, one pending, Zenoh's reassembly buffer,
# allocator slack) and far below the burst (BURST * FRAME_MIB ≈ 158 MiB).
GROWTH_LIMIT_MIB = 24 * FRAME_MIB


def health(session) -> dict:
    for reply in session.get("robot/health/crt-node", timeout=2.0):
        return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("crt-node did not answer its health query")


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

    # Warm up at the burst's size, so buffers of that size exist before the baseline.
    deadline = time.monotonic() + 60
    warm = 0
    while warm < 3:
        assert node.poll() is None, f"crt-node exited: {node.stderr.read()[-2000:]}"
        assert time.monotonic() < deadline, "crt-node never restored a warm-up frame"
        frame = frames[warm % len(frames)]
        frame.step = 10_000 + warm
        del frame.hops[:]
        publisher.publish(frame, now_unix_ns())
        if restored.recv(timeout=2.0) is not None:
            warm += 1
    time.sleep(0.5)
    before = health(session)["frames"]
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

    deadline = time.monotonic() + 60
    while True:
        frames_now = health(session)["frames"]
        arrived = frames_now["in"] - before["in"]
        settled = sum(frames_now[key] - before[key] for key in ("out", "dropped", "rejected"))
        if arrived == BURST and settled == BURST:
            break
        assert node.poll() is None, "crt-node died in the burst"
        assert time.monotonic() < deadline, f"burst not accounted for in 60 s: {frames_now}"
        time.sleep(0.1)
    peak_kib = status_kib(node.pid, "VmHWM" if peak_is_reset else "VmRSS")
    time.sleep(0.5)

    out = frames_now["out"] - before["out"]
    dropped = frames_now["dropped"] - before["dropped"]
    growth_mib = (peak_kib - baseline_kib) / 1024
    print(
        f"burst of {BURST} x {FRAME_MIB:.2f} MiB in {burst_s:.2f} s: {out} restored, {dropped} dropped; "
        f"RSS {baseline_kib / 1024:.1f} MiB, peak {peak_kib / 1024:.1f} MiB "
        f"(+{growth_mib:.1f}, limit {GROWTH_LIMIT_MIB:.0f})"
    )
    assert frames_now["rejected"] == before["rejected"]
    assert dropped > 0, "the burst never outran the node: the test proves nothing"
    assert out + dropped == BURST
    assert restored.stats.arrived - restored_before == out, "restored frames lost between crt-node and us"
    assert growth_mib < GROWTH_LIMIT_MIB, f"crt-node grew {growth_mib:.1f} MiB in a {BURST}-frame burst"
    last = None
    while (received := restored.recv(timeout=0.5)) is not None:
        last = received.message.step
    assert last == BURST - 1, "the newest frame was not the last one restored"
