"""The Zenoh bus from Python; mirrors the Rust ``crt-bus`` crate.

- :func:`loopback_config` / :func:`open_session`: the embedded loopback peer of
  ``deploy/zenoh/loopback-peer.json5`` (a test keeps them equal), or a deployment's config file.
- :class:`HopPublisher`: appends this node's hop, then publishes with congestion control BLOCK.
- :class:`LatestSubscriber`: keeps only the newest undelivered payload, counts what it replaced
  as dropped, and counts and logs payloads that fail validation.
- :func:`ask`: a query retried until some queryable answers (discovery may not have carried a
  freshly started node's queryable to us yet), as ``crt_bus::query::ask``.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import zenoh

from crt_bridge.validate import DEFAULT_LIMITS, Limits, Rejection, decode_action, decode_frame
from crt_bridge.wire import Action, Frame

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
# The transport drops a message larger than this on receipt, before reassembling it (zenoh's
# default is 1 GiB); the same as the decode limit, DEFAULT_LIMITS.max_payload_bytes.
MAX_MESSAGE_SIZE = DEFAULT_LIMITS.max_payload_bytes

T = TypeVar("T", Frame, Action)


def now_unix_ns() -> int:
    """Wall-clock Unix nanoseconds: hops compare stamps across processes, so not monotonic."""
    return time.time_ns()


RENDEZVOUS = "rendezvous"
JOINER = "joiner"


def loopback_config(port: int = DEFAULT_PORT, role: str = JOINER) -> zenoh.Config:
    """The embedded loopback peer (``deploy/zenoh/loopback-{rendezvous,joiner}.json5``).

    The rendezvous holder listens on ``port`` and an ephemeral port and connects to nobody; a
    joiner listens on an ephemeral port and connects to ``port``. Gossip over open links meshes
    them; multicast is off. A listener that cannot bind fails ``open``, which is how a node learns
    that it lost the race for the rendezvous.
    """
    rendezvous = f"tcp/127.0.0.1:{port}"
    if role == RENDEZVOUS:
        listen, connect = [rendezvous, "tcp/127.0.0.1:0"], []
    elif role == JOINER:
        listen, connect = ["tcp/127.0.0.1:0"], [rendezvous]
    else:
        raise ValueError(f"unknown loopback role {role!r}: expected {RENDEZVOUS!r} or {JOINER!r}")
    return zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": listen, "exit_on_failure": True},
                "connect": {
                    "endpoints": connect,
                    "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5},
                },
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
                # The transport's frame-size cap, equal to the decode limit (see MAX_MESSAGE_SIZE).
                "transport": {"link": {"rx": {"max_message_size": MAX_MESSAGE_SIZE}}},
            }
        )
    )


def session_config(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    role: str = JOINER,
) -> zenoh.Config:
    """The same precedence as the Rust ``BusArgs``: a config file replaces the loopback default;
    explicit endpoints replace the config's. Unset arguments fall back to the ``CRT_ZENOH_*``
    environment variables the Rust nodes read. ``role`` picks the loopback form."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
    if zenoh_config:
        try:
            config = zenoh.Config.from_file(zenoh_config)
        except Exception as err:  # zenoh raises its own ZError with the parse message
            raise ValueError(f"cannot load Zenoh config {zenoh_config}: {err}") from err
    else:
        config = loopback_config(port, role)
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    return config


def open_session(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
) -> zenoh.Session:
    """Opens a session; arguments as :func:`session_config`. On the loopback default, takes the
    rendezvous port when it is free and joins otherwise (also when another node wins a race)."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
    if zenoh_config or listen or connect:
        return zenoh.open(session_config(zenoh_config, port, listen, connect))
    if _port_is_free(port):
        try:
            return zenoh.open(loopback_config(port, RENDEZVOUS))
        except zenoh.ZError as err:
            log.debug("rendezvous %d taken meanwhile, joining: %s", port, err)
    return zenoh.open(loopback_config(port, JOINER))


def _with_environment(zenoh_config, port, listen, connect):
    zenoh_config = zenoh_config or os.environ.get("CRT_ZENOH_CONFIG")
    if port is None:
        port = int(os.environ["CRT_ZENOH_PORT"]) if os.environ.get("CRT_ZENOH_PORT") else DEFAULT_PORT
    listen = list(listen) or _env_list("CRT_ZENOH_LISTEN")
    connect = list(connect) or _env_list("CRT_ZENOH_CONNECT")
    return zenoh_config, port, listen, connect


def _port_is_free(port: int) -> bool:
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def add_bus_arguments(parser) -> None:
    """The bus options every Python node's CLI shares (same names as the Rust nodes')."""
    parser.add_argument("--zenoh-config", help="Zenoh json5 config replacing the loopback default")
    parser.add_argument("--zenoh-port", type=int, help=f"loopback rendezvous port (default {DEFAULT_PORT})")
    parser.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    parser.add_argument("--connect", action="append", default=[], help="endpoint to connect to (repeatable)")


def open_session_from_args(args) -> zenoh.Session:
    return open_session(zenoh_config=args.zenoh_config, port=args.zenoh_port, listen=args.listen, connect=args.connect)


def action_for(frame: Frame, values) -> Action:
    """An Action for ``frame``'s step that carries the frame's hops, so the whole
    observation-to-action loop can be timed hop by hop (the publisher appends the actor's hop)."""
    action = Action(episode=frame.episode, step=frame.step)
    action.action.extend(float(value) for value in values)
    action.hops.extend(frame.hops)
    return action


class HopPublisher:
    """Publishes one key as one named node, stamping the node's hop on every message."""

    def __init__(self, session: zenoh.Session, key: str, node: str):
        self.key = key
        self.node = node
        # BLOCK: a frame dropped silently inside the transport would break lockstep evaluation;
        # the subscribers' latest-only slots already bound what a slow consumer holds.
        self._publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def publish(self, message: Frame | Action, recv_unix_ns: int) -> None:
        """Appends ``Hop(node, recv_unix_ns, send=now)`` to ``message`` and publishes it."""
        message.hops.add(node=self.node, recv_unix_ns=recv_unix_ns, send_unix_ns=now_unix_ns())
        self._publisher.put(message.SerializeToString())

    def publish_raw(self, payload: bytes) -> None:
        """Publishes bytes as they are: for tests and tools that speak raw payloads."""
        self._publisher.put(payload)

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Waits until a subscriber matches this key (a put before discovery is lost)."""
        deadline = time.monotonic() + timeout
        while not self._publisher.matching_status.matching:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def undeclare(self) -> None:
        self._publisher.undeclare()


@dataclass
class Received(Generic[T]):
    message: T
    recv_unix_ns: int


@dataclass
class SubscriberStats:
    """Every payload that arrived is exactly one of: pending, accepted, rejected, dropped."""

    arrived: int = 0
    accepted: int = 0
    dropped: int = 0
    rejected: int = 0
    rejected_by_kind: Counter = field(default_factory=Counter)


class LatestSubscriber(Generic[T]):
    """Subscribes one key and yields its newest valid message (sensor-data semantics)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        decode: Callable[[bytes, Limits], T],
        limits: Limits = DEFAULT_LIMITS,
    ):
        self.key = key
        self.stats = SubscriberStats()
        self._decode = decode
        self._limits = limits
        self._pending: tuple[bytes, int] | None = None
        self._ready = threading.Condition()
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    @classmethod
    def frames(cls, session: zenoh.Session, key: str, limits: Limits = DEFAULT_LIMITS) -> LatestSubscriber[Frame]:
        return cls(session, key, decode_frame, limits)

    @classmethod
    def actions(cls, session: zenoh.Session, key: str, limits: Limits = DEFAULT_LIMITS) -> LatestSubscriber[Action]:
        return cls(session, key, decode_action, limits)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        pending = (sample.payload.to_bytes(), now_unix_ns())
        with self._ready:
            self.stats.arrived += 1
            if self._pending is not None:
                self.stats.dropped += 1
            self._pending = pending
            self._ready.notify()

    def recv(self, timeout: float | None = None) -> Received[T] | None:
        """The next payload that validates, or None after ``timeout`` seconds. Rejected payloads
        are counted and logged on the way, never raised."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._ready:
                while self._pending is None:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None
                    self._ready.wait(remaining)
                payload, recv_unix_ns = self._pending
                self._pending = None
            try:
                message = self._decode(payload, self._limits)
            except Rejection as rejection:
                with self._ready:
                    self.stats.rejected += 1
                    self.stats.rejected_by_kind[rejection.kind] += 1
                log.warning(
                    "rejected payload on %s (%s, %d bytes): %s", self.key, rejection.kind, len(payload), rejection
                )
                continue
            with self._ready:
                self.stats.accepted += 1
            return Received(message, recv_unix_ns)

    def undeclare(self) -> None:
        self._subscriber.undeclare()


class Unanswered(TimeoutError):
    """No queryable answered on a key before the deadline."""


class Refused(RuntimeError):
    """A queryable answered with an error reply; the message is its text."""

    def __init__(self, key: str, text: str):
        super().__init__(f"{key} refused: {text}")
        self.key = key
        self.text = text


# One get's own timeout and the pause between unanswered tries (as crt_bus::query).
ASK_ATTEMPT_TIMEOUT_S = 2.0
ASK_RETRY_PAUSE_S = 0.05


def ask(session: zenoh.Session, key: str, payload: bytes | None = None, patience: float = 10.0) -> bytes:
    """The payload of the first reply on ``key``, asked again until a reply comes or ``patience``
    seconds pass. A get that no queryable matched ends at once with no reply, exactly like one to
    a node that is gone; only asking again tells a node still being discovered from a dead one.

    Raises :class:`Refused` on an error reply, :class:`Unanswered` when nobody answered.
    """
    started = time.monotonic()
    deadline = started + patience
    attempts = 0
    while True:
        attempts += 1
        attempt_timeout = max(0.001, min(ASK_ATTEMPT_TIMEOUT_S, deadline - time.monotonic()))
        for reply in session.get(key, payload=payload, timeout=attempt_timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise Refused(key, reply.err.payload.to_bytes().decode(errors="replace"))
        if time.monotonic() + ASK_RETRY_PAUSE_S >= deadline:
            raise Unanswered(f"no reply on {key} after {attempts} tries over {time.monotonic() - started:.2f} s")
        time.sleep(ASK_RETRY_PAUSE_S)


def _env_list(name: str) -> list[str]:
    return [item for item in os.environ.get(name, "").split(",") if item]
