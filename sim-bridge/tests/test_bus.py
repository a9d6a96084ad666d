"""The Python bus in one process: config parity with deploy/, validation, loopback pub/sub."""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh

from crt_bridge.bus import (
    JOINER,
    RENDEZVOUS,
    HopPublisher,
    LatestSubscriber,
    loopback_config,
    now_unix_ns,
    open_session,
    session_config,
)
from crt_bridge.bus.validate import Limits, Rejection, decode_frame
from crt_bridge.bus.wire import ENCODING_RGB8, Frame
from crt_bridge.tools.probe import synthetic_frame

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
@pytest.mark.parametrize("role", [RENDEZVOUS, JOINER])
def test_loopback_defaults_match_the_deploy_files(role):
    shipped = zenoh.Config.from_file(str(DEPLOY / f"loopback-{role}.json5"))
    built = loopback_config(role=role)
    # The whole config, every default Zenoh fills in included: nothing can differ unnoticed.
    assert json.loads(str(built)) == json.loads(str(shipped))


def test_racing_sessions_still_meet(port):
    with ThreadPoolExecutor(2) as pool:
        first, second = pool.map(lambda _: open_session(port=port), range(2))
    try:
        subscriber = LatestSubscriber.frames(first, "test/race")
        publisher = HopPublisher(second, "test/race", "racer")
        assert publisher.wait_for_subscriber(10), "the racers never met"
        publisher.publish(_frame(), now_unix_ns())
        assert subscriber.recv(timeout=10).message.step == 2
    finally:
        first.close()
        second.close()


def test_default_never_leaves_loopback(monkeypatch):
    for name in ("CRT_ZENOH_CONFIG", "CRT_ZENOH_PORT", "CRT_ZENOH_LISTEN", "CRT_ZENOH_CONNECT"):
        monkeypatch.delenv(name, raising=False)
    for role in (RENDEZVOUS, JOINER):
        config = session_config(role=role)
        for key in ("listen/endpoints", "connect/endpoints"):
            endpoints = json.loads(config.get_json(key))
            assert all(endpoint.startswith("tcp/127.0.0.1:") for endpoint in endpoints)
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_environment_endpoints_override_like_the_rust_nodes(monkeypatch):
    monkeypatch.setenv("CRT_ZENOH_CONNECT", "tcp/127.0.0.1:9002,tcp/127.0.0.1:9003")
    config = session_config(listen=["tcp/127.0.0.1:9001"])
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9001"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9002", "tcp/127.0.0.1:9003"]


def test_shared_memory_follows_the_switch_the_environment_and_the_config(monkeypatch):
    from crt_bridge.bus.session import shm_enabled

    monkeypatch.delenv("CRT_ZENOH_SHM", raising=False)
    assert shm_enabled(session_config())  # the loopback default
    assert not shm_enabled(session_config(shm="off"))
    assert not shm_enabled(session_config(zenoh_config=str(DEPLOY / "router.json5")))
    assert shm_enabled(session_config(zenoh_config=str(DEPLOY / "router.json5"), shm="on"))
    monkeypatch.setenv("CRT_ZENOH_SHM", "off")
    assert not shm_enabled(session_config())
    with pytest.raises(ValueError, match="'on' or 'off'"):
        session_config(shm="maybe")


def test_a_pool_too_small_for_a_message_sends_it_as_bytes_and_counts_it():
    from crt_bridge.bus.shm import ShmPool

    pool = ShmPool(64 << 10)
    small, large = b"x" * 1000, b"y" * (128 << 10)
    assert bytes(pool.payload(small)) == small and pool.written == 1
    assert pool.payload(large) is large and pool.fallbacks == 1


def test_a_missing_config_file_is_a_clear_error():
    with pytest.raises(ValueError, match="/nonexistent/zenoh.json5"):
        session_config(zenoh_config="/nonexistent/zenoh.json5")


def _frame(width=4, height=2, data_len=None) -> Frame:
    frame = Frame(episode=1, step=2)
    frame.images.add(
        camera="corner2",
        width=width,
        height=height,
        encoding=ENCODING_RGB8,
        data=bytes(width * height * 3 if data_len is None else data_len),
    )
    return frame


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"", "no_images"),
        (b"\xff\xff\xff\xff not protobuf", "malformed"),
        (_frame(8, 8).SerializeToString()[:-20], "malformed"),
        (_frame(100_000, 100_000, data_len=12).SerializeToString(), "bad_dimensions"),
        (_frame(4, 2, data_len=23).SerializeToString(), "size_mismatch"),
        (_frame(0, 5, data_len=0).SerializeToString(), "bad_dimensions"),
    ],
)
def test_validation_refuses_with_a_stable_kind(payload, kind):
    with pytest.raises(Rejection) as refused:
        decode_frame(payload)
    assert refused.value.kind == kind


def test_payload_limit_is_checked_before_parsing():
    with pytest.raises(Rejection) as refused:
        decode_frame(b"\xff" * 200, Limits(max_payload_bytes=100))
    assert refused.value.kind == "payload_too_large"


@pytest.fixture
def pair(port):
    subscriber_session = open_session(port=port)
    publisher_session = open_session(port=port)
    subscriber = LatestSubscriber.frames(subscriber_session, "test/py")
    publisher = HopPublisher(publisher_session, "test/py", "py-source")
    assert publisher.wait_for_subscriber(10), "the two loopback sessions never found each other"
    yield publisher, subscriber
    publisher_session.close()
    subscriber_session.close()


def test_a_frame_crosses_two_sessions_with_its_hop(pair):
    publisher, subscriber = pair
    sent = synthetic_frame(7, 16, 8, ["corner2", "wrist"], episode=3)
    before = now_unix_ns()
    publisher.publish(sent, before)
    received = subscriber.recv(timeout=10)
    assert received is not None
    got = received.message
    assert (got.episode, got.step) == (3, 7)
    assert [image.data for image in got.images] == [image.data for image in sent.images]
    assert [hop.node for hop in got.hops] == ["py-source"]
    assert got.hops[0].recv_unix_ns == before <= got.hops[0].send_unix_ns <= received.recv_unix_ns


def test_hostile_payloads_are_counted_and_the_next_good_frame_arrives(pair):
    publisher, subscriber = pair
    for payload in (
        b"junk \xff",
        _frame(8, 8).SerializeToString()[:-20],
        _frame(100_000, 100_000, data_len=12).SerializeToString(),
    ):
        publisher.publish_raw(payload)
        assert subscriber.recv(timeout=0.5) is None
    publisher.publish(_frame(), now_unix_ns())
    assert subscriber.recv(timeout=10).message.step == 2
    assert subscriber.stats.rejected == 3
    assert subscriber.stats.rejected_by_kind == {"malformed": 2, "bad_dimensions": 1}
    assert subscriber.stats.accepted == 1


def test_a_burst_keeps_only_the_newest_and_counts_the_rest(pair):
    publisher, subscriber = pair
    for step in range(20):
        publisher.publish(synthetic_frame(step, 8, 8, ["corner2"]), now_unix_ns())
    deadline = time.monotonic() + 10
    while subscriber.stats.arrived < 20:
        assert time.monotonic() < deadline, "the burst never fully arrived"
        time.sleep(0.01)
    assert subscriber.recv(timeout=1).message.step == 19
    assert subscriber.stats.dropped == 19


def test_the_key_space_is_the_rust_one():
    """keys.py mirrors services/bus/src/keys.rs: the same names, the same key expressions."""
    import re

    from crt_bridge.bus import keys

    rust = (Path(__file__).resolve().parents[2] / "services" / "bus" / "src" / "keys.rs").read_text()
    declared = dict(re.findall(r'pub const (\w+): &str = "([^"]+)";', rust))
    assert declared, "no keys found in keys.rs"
    python = {name: value for name, value in vars(keys).items() if name.isupper()}
    assert python == declared
    assert keys.health("crt-node") == "robot/health/crt-node" and 'format!("robot/health/{node}")' in rust


def test_a_node_too_busy_for_the_first_try_is_asked_again(port):
    """The session's own "Timeout" error reply (a matched queryable that did not answer within the
    try) is not the node refusing: ask asks again and gets the answer."""
    from crt_bridge.bus import ask, query

    session = open_session(port=port)
    calls: list[float] = []

    def busy_then_ready(q) -> None:
        calls.append(time.monotonic())
        if len(calls) == 1:
            time.sleep(query.ASK_ATTEMPT_TIMEOUT_S + 0.3)  # the first try times out meanwhile
            return
        q.reply("test/busy", b"here")

    queryable = session.declare_queryable("test/busy", busy_then_ready)
    try:
        assert ask(session, "test/busy", patience=20) == b"here"
        assert len(calls) >= 2
    finally:
        queryable.undeclare()
        session.close()
