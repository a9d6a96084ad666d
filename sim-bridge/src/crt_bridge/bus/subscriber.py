"""A latest-only subscriber (sensor-data semantics); mirrors ``crt_bus::subscriber``.

It keeps only the newest undelivered payload, counts what it replaced as dropped, and counts and
logs payloads that fail validation. Several subscribers may share one condition (``ready``), so that
one consumer can wait for the first payload on any of their keys (crt-vla waits on restored and
corrupted frames at once); the Rust twin has no such consumer yet and no such option.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import zenoh

from crt_bridge.bus.clock import now_unix_ns
from crt_bridge.bus.validate import DEFAULT_LIMITS, Limits, Rejection, decode_action, decode_frame
from crt_bridge.bus.wire import Action, Frame

log = logging.getLogger(__name__)

T = TypeVar("T", Frame, Action)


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
        ready: threading.Condition | None = None,
    ):
        self.key = key
        self.stats = SubscriberStats()
        self._decode = decode
        self._limits = limits
        self._pending: tuple[bytes, int] | None = None
        self._ready = ready if ready is not None else threading.Condition()
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    @classmethod
    def frames(cls, session: zenoh.Session, key: str, limits: Limits = DEFAULT_LIMITS,
               ready: threading.Condition | None = None) -> LatestSubscriber[Frame]:
        return cls(session, key, decode_frame, limits, ready)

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

    @property
    def waiting(self) -> bool:
        """A payload is in the slot. Read under the shared ``ready`` condition to wait on it."""
        return self._pending is not None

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
