"""Hostile payloads against the real nodes (corrupt-node, crt-node) on their input keys.

The nodes' own tests cover garbage bytes, a truncated frame, a header claiming 100 000 px, an
image one byte short and zero sizes. Here, the rest of what validation refuses, each counted
under its kind and none of them producing output: an empty payload, a length prefix claiming
exabytes, an unknown encoding, nine images, a second image that lies about its size after a good
first one (no half-restored frame), an image taller than the side limit whose bytes match its
header, an oversized state vector; and a payload over the transport's 64 MiB frame cap, which
never reaches the node at all. After all of them the node still serves the next good frame.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from crt_bridge.bus import MAX_MESSAGE_SIZE, HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.probe import synthetic_frame
from crt_bridge.wire import ENCODING_RGB8, Frame

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"


def good(step: int, cameras=("agentview", "wrist")) -> Frame:
    return synthetic_frame(step, 8, 8, list(cameras))


def hostile() -> list[tuple[str, bytes]]:
    """(expected rejection kind, payload); kind None: the transport drops it before the node."""
    unknown_encoding = good(1, ["agentview"])
    unknown_encoding.images[0].encoding = 7
    nine = good(1, [f"cam{i}" for i in range(9)])
    second_lies = good(1)
    second_lies.images[1].width = 9  # 9x8x3 = 216 bytes claimed, 192 present
    tall = Frame(step=1)
    tall.images.add(camera="agentview", width=1, height=5000, encoding=ENCODING_RGB8, data=bytes(15000))
    long_state = good(1)
    long_state.state.extend([0.0] * 2000)
    # Field 4 (images), wire type 2, then a varint length of 2^62: a decoder that trusted it would
    # try to allocate exabytes.
    huge_length = bytes([4 << 3 | 2]) + bytes([0x80] * 8 + [0x40]) + b"\x00" * 16
    return [
        ("no_images", b""),
        ("malformed", huge_length),
        ("unsupported_encoding", unknown_encoding.SerializeToString()),
        ("too_many_images", nine.SerializeToString()),
        ("size_mismatch", second_lies.SerializeToString()),
        ("bad_dimensions", tall.SerializeToString()),
        ("vector_too_long", long_state.SerializeToString()),
        (None, bytes(MAX_MESSAGE_SIZE + 1024)),
    ]


def health(session, timeout: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.get("robot/health/crt-node", timeout=1.0):
            return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.05)
    raise AssertionError("crt-node did not answer its health query")


def exchange(publisher: HopPublisher, output: LatestSubscriber, step: int, timeout: float = 30.0) -> Frame:
    """Publishes good frames of ``step`` until one comes out (discovery may eat the first). Each
    try waits long enough that a loaded machine's slow restore is not mistaken for a lost frame."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publisher.publish(good(step), now_unix_ns())
        received = output.recv(timeout=3.0)
        if received is not None:
            assert received.message.step == step
            return received.message
    raise AssertionError(f"step {step} never came out")


def test_crt_node_counts_every_hostile_payload_by_kind_and_stays_up(port, rust_bin, spawn):
    node = spawn(rust_bin("crt-node"), "--model", str(FIXTURES / "identity-dynamic.onnx"), "--zenoh-port", str(port))
    session = open_session(port=port)
    publisher = HopPublisher(session, "robot/cam/corrupted", "sim")
    output = LatestSubscriber.frames(session, "robot/cam/restored")
    exchange(publisher, output, 0)
    # A second try of step 0 may still be on its way out: let it land before taking stock.
    while output.recv(timeout=1.0) is not None:
        pass
    before = health(session)["frames"]
    for kind, payload in hostile():
        publisher.publish_raw(payload)
        deadline = time.monotonic() + 10
        if kind is None:
            time.sleep(1.0)  # give a payload that got through time to be counted
            continue
        while health(session)["frames"]["rejected_by_kind"].get(kind, 0) <= before["rejected_by_kind"].get(kind, 0):
            assert node.poll() is None, f"crt-node died on {kind}: {node.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, f"{kind} never counted: {health(session)}"
            time.sleep(0.05)
    late = output.recv(timeout=0.5)
    assert late is None or late.message.step == 0, "a hostile payload produced a restored frame"
    assert exchange(publisher, output, 99).step == 99
    after = health(session)["frames"]
    expected = [kind for kind, _ in hostile() if kind]
    assert after["rejected"] - before["rejected"] == len(expected), after
    for kind in expected:
        assert after["rejected_by_kind"][kind] - before["rejected_by_kind"].get(kind, 0) == 1, (kind, after)
    assert "payload_too_large" not in after["rejected_by_kind"], "the over-cap payload reached the node"
    # in counts arrivals: the hostile payloads that reached the node and the good frame(s) after.
    accounted = sum(after[k] - before[k] for k in ("rejected", "out", "dropped"))
    assert after["in"] - before["in"] == accounted, after
    assert node.poll() is None


def test_corrupt_node_survives_every_hostile_payload_and_emits_only_good_frames(port, rust_bin, spawn):
    node = spawn(rust_bin("corrupt-node"), "--corruption", "horizontal-lines:0.2", "--zenoh-port", str(port))
    session = open_session(port=port)
    publisher = HopPublisher(session, "robot/cam/raw", "sim")
    output = LatestSubscriber.frames(session, "robot/cam/corrupted")
    exchange(publisher, output, 0)
    outputs_before = output.stats.arrived
    for kind, payload in hostile():
        publisher.publish_raw(payload)
        time.sleep(0.2)
        assert node.poll() is None, f"corrupt-node died on {kind}: {node.stderr.read()[-2000:]}"
    time.sleep(1.0)
    assert output.stats.arrived == outputs_before, "a hostile payload produced a corrupted frame"
    frame = exchange(publisher, output, 99)
    assert frame.HasField("corruption") and len(frame.images) == 2
    assert output.stats.rejected == 0
