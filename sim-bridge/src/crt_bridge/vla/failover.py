"""Frames from a primary key, with a fallback when the primary goes quiet.

A VLA node normally acts on ``robot/cam/restored``. If crt-node dies, those frames stop while the
simulator keeps publishing, and the corrupted stream still carries every step. :class:`FailoverFrames`
waits for the frame of the step it is asked for on the primary key; when none comes within
``primary_timeout`` it either takes that step's frame from the fallback key (``policy="fallback"``)
or keeps waiting (``policy="hold"``, the caller's own timeout then decides). Each switch is
recorded as an event, so the episode record says what happened, and the primary is used again as
soon as it delivers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from crt_bridge.bus import LatestSubscriber, Received
from crt_bridge.bus.wire import Frame

FALLBACK = "fallback"
HOLD = "hold"


@dataclass
class FailoverEvent:
    episode: int
    step: int
    what: str  # "primary-lost" or "primary-back"
    unix_ns: int


@dataclass
class FailoverStats:
    primary_frames: int = 0
    fallback_frames: int = 0
    events: list[FailoverEvent] = field(default_factory=list)


class FailoverFrames:
    def __init__(
        self,
        primary: LatestSubscriber,
        fallback: LatestSubscriber | None,
        *,
        primary_timeout: float,
        policy: str = FALLBACK,
        max_events: int = 10_000,
    ):
        if policy not in (FALLBACK, HOLD):
            raise ValueError(f"unknown failover policy {policy!r}: expected {FALLBACK!r} or {HOLD!r}")
        if policy == FALLBACK and fallback is None:
            raise ValueError("policy 'fallback' needs a fallback subscriber")
        self.primary = primary
        self.fallback = fallback
        self.primary_timeout = primary_timeout
        self.policy = policy
        self.max_events = max_events
        self.stats = FailoverStats()
        self.on_fallback = False

    def recv(self, episode: int, step: int, timeout: float) -> Received[Frame] | None:
        """The frame of (episode, step), or None after ``timeout`` seconds in all. Frames of other
        steps are skipped (they are stale in lockstep)."""
        deadline = time.monotonic() + timeout
        primary_deadline = time.monotonic() + (self.primary_timeout if not self.on_fallback else 0.0)
        while time.monotonic() < deadline:
            wait = max(0.0, min(primary_deadline, deadline) - time.monotonic())
            received = _matching(self.primary, episode, step, wait if wait > 0 else 0.005)
            if received is not None:
                if self.on_fallback:
                    self._event(episode, step, "primary-back")
                    self.on_fallback = False
                self.stats.primary_frames += 1
                return received
            if time.monotonic() < primary_deadline or self.policy == HOLD:
                continue
            if not self.on_fallback:
                self._event(episode, step, "primary-lost")
                self.on_fallback = True
            received = _matching(self.fallback, episode, step, max(0.0, deadline - time.monotonic()))
            if received is not None:
                self.stats.fallback_frames += 1
                return received
        return None

    def _event(self, episode: int, step: int, what: str) -> None:
        if len(self.stats.events) < self.max_events:
            self.stats.events.append(FailoverEvent(episode, step, what, time.time_ns()))


def _matching(subscriber: LatestSubscriber, episode: int, step: int, timeout: float) -> Received[Frame] | None:
    deadline = time.monotonic() + timeout
    while True:
        received = subscriber.recv(timeout=max(0.0, deadline - time.monotonic()))
        if received is None:
            return None
        frame = received.message
        if (frame.episode, frame.step) == (episode, step):
            return received
        if time.monotonic() >= deadline:
            return None
