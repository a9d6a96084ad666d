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

import time
from pathlib import Path

from conditions import health_until, idle, until

from crt_bridge.bus import MAX_MESSAGE_SIZE, HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.validate import decode_frame
from crt_bridge.bus.wire import ENCODING_RGB8, Frame
from crt_bridge.tools.probe import synthetic_frame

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


def exchange(publisher: HopPublisher, output: LatestSubscriber, step: int, timeout: float = 30.0) -> tuple[Frame, int]:
    """Publishes good frames of ``step`` until one comes out (discovery may eat the first); returns
    it and how many were published. Each try waits long enough that a loaded machine's slow
    restore is not mistaken for a lost frame."""
    deadline = time.monotonic() + timeout
    tries = 0
    while time.monotonic() < deadline:
        publisher.publish(good(step), now_unix_ns())
        tries += 1
        received = output.recv(timeout=3.0)
        if received is not None:
            assert received.message.step == step
            return received.message, tries
    raise AssertionError(f"step {step} never came out after {tries} tries")


def test_crt_node_counts_every_hostile_payload_by_kind_and_stays_up(port, rust_bin, spawn):
    node = spawn(rust_bin("crt-node"), "--model", str(FIXTURES / "identity-dynamic.onnx"), "--zenoh-port", str(port))
    session = open_session(port=port)
    publisher = HopPublisher(session, "robot/cam/corrupted", "sim")
    output = LatestSubscriber.frames(session, "robot/cam/restored")
    # Once crt-node's subscriber matches, no try is lost on the way in: the node's count of
    # arrivals can be checked exactly.
    assert publisher.wait_for_subscriber(20), "crt-node never subscribed to robot/cam/corrupted"
    _, warm_tries = exchange(publisher, output, 0)
    # Take stock once every try of step 0 has reached the node and been dealt with.
    before = health_until(
        session, lambda h: h.messages.arrived == warm_tries and idle(h), "step 0 settled", 20
    ).messages
    expected = [kind for kind, _ in hostile() if kind]
    for kind, payload in hostile():
        publisher.publish_raw(payload)
        if kind is None:
            continue  # it never arrives; the count of arrivals below proves it
        health_until(
            session,
            lambda h, kind=kind: h.messages.rejected_by_kind.get(kind, 0) > before.rejected_by_kind.get(kind, 0),
            f"a {kind} rejection",
            10,
            process=node,
        )
    # Step 99 comes out after everything published before it: the over-cap payload has had its
    # chance to arrive. Arrivals must be the hostile payloads with a kind, and step 99's tries.
    late = output.recv(timeout=0.5)
    assert late is None or late.message.step == 0, "a hostile payload produced a restored frame"
    _, tries = exchange(publisher, output, 99)
    arrivals = len(expected) + tries
    after = health_until(
        session,
        lambda h: h.messages.arrived - before.arrived == arrivals and idle(h),
        f"{arrivals} arrivals settled",
        20,
    ).messages
    assert after.rejected - before.rejected == len(expected), after
    for kind in expected:
        assert after.rejected_by_kind[kind] - before.rejected_by_kind.get(kind, 0) == 1, (kind, after)
    assert "payload_too_large" not in after.rejected_by_kind, "the over-cap payload reached the node"
    assert node.poll() is None


def test_corrupt_node_survives_every_hostile_payload_and_emits_only_good_frames(port, rust_bin, spawn):
    node = spawn(rust_bin("corrupt-node"), "--corruption", "horizontal-lines:0.2", "--zenoh-port", str(port))
    session = open_session(port=port)
    publisher = HopPublisher(session, "robot/cam/raw", "sim")
    output = LatestSubscriber.frames(session, "robot/cam/corrupted")
    exchange(publisher, output, 0)
    # Every output, not only the newest: a hostile payload that produced a frame must show up.
    outputs: list[int] = []
    tap = session.declare_subscriber(
        "robot/cam/corrupted", lambda sample: outputs.append(decode_frame(sample.payload.to_bytes()).step)
    )
    for kind, payload in hostile():
        publisher.publish_raw(payload)
        assert node.poll() is None, f"corrupt-node died on {kind}: {node.stderr.read()[-2000:]}"
    # The node handles its input in order, so step 99's output comes after any a hostile payload
    # could have made (a late duplicate of step 0 from the first exchange is allowed).
    frame, _ = exchange(publisher, output, 99)
    until(lambda: 99 in outputs, "step 99 on the tap", 10, lambda: outputs)
    tap.undeclare()
    assert set(outputs[: outputs.index(99)]) <= {0}, f"a hostile payload produced a corrupted frame: {outputs}"
    assert node.poll() is None, f"corrupt-node died: {node.stderr.read()[-2000:]}"
    assert frame.HasField("corruption") and len(frame.images) == 2
    assert output.stats.rejected == 0
