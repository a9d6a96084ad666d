"""Python and Rust nodes on one loopback bus: frames cross in both directions, whole."""

from __future__ import annotations

import hashlib
import json
import sys

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.tools.probe import frame_summary, synthetic_frame


def wait_for_line(stream, needle: str, process) -> None:
    for line in stream:
        if needle in line:
            return
    raise AssertionError(f"process exited ({process.poll()}) before printing {needle!r}")


def test_a_python_frame_is_decoded_by_a_rust_subscriber(port, rust_bin, spawn):
    tap = spawn(
        rust_bin("crt-tap"), "--key", "test/xlang", "--count", "2", "--timeout-s", "20", "--zenoh-port", str(port)
    )
    wait_for_line(tap.stderr, "subscribed", tap)

    session = open_session(port=port)
    try:
        publisher = HopPublisher(session, "test/xlang", "py-source")
        assert publisher.wait_for_subscriber(10), "crt-tap never matched"
        sent = [synthetic_frame(step, 32, 24, ["agentview", "wrist"], episode=5) for step in range(2)]
        for frame in sent:
            publisher.publish(frame, now_unix_ns())
            # crt-tap keeps the latest only: give it time to take each one.
            tap_line = json.loads(tap.stdout.readline())
            expected = frame_summary("test/xlang", frame, tap_line["recv_unix_ns"])
            assert tap_line == expected
            assert tap_line["hops"][-1]["node"] == "py-source"
    finally:
        session.close()
    assert tap.wait(timeout=20) == 0, tap.stderr.read()


def test_a_rust_frame_is_decoded_by_a_python_subscriber(port, rust_bin, spawn):
    session = open_session(port=port)
    try:
        subscriber = LatestSubscriber.frames(session, "test/xlang-back")
        probe = spawn(
            rust_bin("crt-probe"),
            "--key",
            "test/xlang-back",
            "--count",
            "3",
            "--width",
            "40",
            "--height",
            "30",
            "--cameras",
            "corner2,wrist",
            "--period-ms",
            "300",
            "--zenoh-port",
            str(port),
        )
        steps = []
        for _ in range(3):
            received = subscriber.recv(timeout=20)
            assert received is not None, (
                f"no frame from crt-probe: {probe.stderr.read() if probe.poll() is not None else ''}"
            )
            frame = received.message
            # The Rust probe and the Python probe draw the same gradient, byte for byte.
            twin = synthetic_frame(frame.step, 40, 30, ["corner2", "wrist"])
            assert [hashlib.sha256(i.data).digest() for i in frame.images] == [
                hashlib.sha256(i.data).digest() for i in twin.images
            ]
            assert [hop.node for hop in frame.hops] == ["crt-probe"]
            assert frame.hops[0].send_unix_ns <= received.recv_unix_ns
            steps.append(frame.step)
        assert steps == [0, 1, 2]
        assert subscriber.stats.rejected == 0
    finally:
        session.close()
    assert probe.wait(timeout=20) == 0, probe.stderr.read()


def test_the_rust_tap_survives_hostile_payloads_from_python(port, rust_bin, spawn):
    tap = spawn(
        rust_bin("crt-tap"),
        "--key",
        "test/xlang-hostile",
        "--count",
        "1",
        "--timeout-s",
        "20",
        "--zenoh-port",
        str(port),
    )
    wait_for_line(tap.stderr, "subscribed", tap)
    session = open_session(port=port)
    try:
        publisher = HopPublisher(session, "test/xlang-hostile", "py-hostile")
        assert publisher.wait_for_subscriber(10)
        lying = synthetic_frame(0, 4, 4, ["corner2"])
        lying.images[0].width = 100_000
        lying.images[0].height = 100_000
        for payload in (
            b"not protobuf \xff\xff",
            synthetic_frame(0, 8, 8, ["c"]).SerializeToString()[:-9],
            lying.SerializeToString(),
        ):
            publisher.publish_raw(payload)
            # One at a time: the tap logs each rejection, so wait for that line before the next
            # payload (a second one sent sooner could replace the first unseen).
            wait_for_line(tap.stderr, "rejected payload", tap)
        good = synthetic_frame(9, 8, 8, ["corner2"])
        publisher.publish(good, now_unix_ns())
        line = json.loads(tap.stdout.readline())
        assert line["step"] == 9
    finally:
        session.close()
    assert tap.wait(timeout=20) == 0
    stats = tap.stderr.read()
    assert "rejected: 3" in stats, stats
    print(stats, file=sys.stderr)


def _python_frames_to_crt_hop_listen(port, rust_bin, spawn, tmp_path, shm: str) -> tuple[dict, object]:
    """Three two-camera frames from the Python publisher (with a pool when ``shm`` is on) to the
    Rust ``crt-hop-listen``, one at a time; its JSON result and the Python pool."""
    from crt_bridge.bus.session import frame_pool

    out = tmp_path / f"hop-{shm}.json"
    listener = spawn(rust_bin("crt-hop-listen"), "--zenoh-port", str(port), "--shm", shm, "--key", "test/shm",
                     "--frames", "3", "--warmup", "0", "--timeout-s", "20", "--json", str(out))
    wait_for_line(listener.stderr, "ready", listener)
    session = open_session(port=port, shm=shm)
    try:
        pool = frame_pool(shm=shm)
        publisher = HopPublisher(session, "test/shm", "py-source", shm=pool)
        acks = LatestSubscriber.actions(session, "test/shm/ack")
        assert publisher.wait_for_subscriber(10), "crt-hop-listen never matched"
        for step in range(3):
            publisher.publish(synthetic_frame(step, 120, 120, ["agentview", "wrist"]), now_unix_ns())
            ack = acks.recv(timeout=20)
            assert ack is not None and ack.message.step == step, f"frame {step} not acknowledged"
    finally:
        session.close()
    assert listener.wait(timeout=20) == 0, listener.stderr.read()
    return json.loads(out.read_text()), pool


def test_python_frames_reach_rust_in_shared_memory_when_it_is_on(port, rust_bin, spawn, tmp_path):
    result, pool = _python_frames_to_crt_hop_listen(port, rust_bin, spawn, tmp_path, "on")
    assert result["shm"] is True
    assert result["arrived_in_shm"] == 3, result
    assert (pool.written, pool.fallbacks) == (3, 0)


def test_with_shared_memory_off_python_frames_reach_rust_as_bytes(port, rust_bin, spawn, tmp_path):
    result, pool = _python_frames_to_crt_hop_listen(port, rust_bin, spawn, tmp_path, "off")
    assert pool is None
    assert result["shm"] is False
    assert result["arrived_in_shm"] == 0, result
