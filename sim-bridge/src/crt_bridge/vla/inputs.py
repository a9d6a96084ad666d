"""The frames crt-vla acts on: one key's (raw, corrupted), or restored frames with the corrupted
stream beside them, so :mod:`crt_bridge.vla.failover` can tell when crt-node has gone quiet.

Both inputs answer :meth:`next` with what to do, in order: :class:`~crt_bridge.vla.failover.Pick`
(a frame to act on, with its key) and :class:`~crt_bridge.vla.failover.Event` (a loss, a return,
a stop). Every subscriber is latest-only, as everywhere on the bus.
"""

from __future__ import annotations

import threading
import time

from crt_bridge.bus import LatestSubscriber, SubscriberStats, keys, now_unix_ns
from crt_bridge.vla.failover import Event, Failover, Pick


class KeyInput:
    """The frames of one key, each acted on as it comes."""

    def __init__(self, session, key: str):
        self.key = key
        self._frames = LatestSubscriber.frames(session, key)

    @property
    def keys(self) -> list[str]:
        return [self.key]

    @property
    def stats(self) -> SubscriberStats:
        return self._frames.stats

    def settings(self) -> dict[str, str]:
        return {}

    def next(self, timeout: float) -> list[Pick | Event]:
        received = self._frames.recv(timeout=timeout)
        return [] if received is None else [Pick(received, self.key)]

    def undeclare(self) -> None:
        self._frames.undeclare()


class RestoredInput:
    """Restored frames, and corrupted ones for the failover: one consumer waits on both keys (one
    shared condition) or on the next deadline, whichever comes first."""

    key = keys.CAM_RESTORED

    def __init__(self, session, failover: Failover):
        self.failover = failover
        self._ready = threading.Condition()
        self._restored = LatestSubscriber.frames(session, keys.CAM_RESTORED, ready=self._ready)
        self._corrupted = LatestSubscriber.frames(session, keys.CAM_CORRUPTED, ready=self._ready)

    @property
    def keys(self) -> list[str]:
        return [keys.CAM_RESTORED, keys.CAM_CORRUPTED]

    @property
    def stats(self) -> SubscriberStats:
        """Both subscribers' counts together (every step arrives twice: corrupted and restored)."""
        total = SubscriberStats()
        for part in (self._restored.stats, self._corrupted.stats):
            total.arrived += part.arrived
            total.accepted += part.accepted
            total.dropped += part.dropped
            total.rejected += part.rejected
            total.rejected_by_kind.update(part.rejected_by_kind)
        return total

    def settings(self) -> dict[str, str]:
        failover = self.failover
        return {"restorer": failover.state(), "frame_period_ms": f"{1e3 * failover.period_s:.1f}",
                "loss_deadline_ms": f"{1e3 * failover.deadline_s:.1f}",
                "frame_period": "given" if failover.frame_period_s is not None else "measured"}

    def next(self, timeout: float) -> list[Pick | Event]:
        """Waits up to ``timeout`` s for a frame on either key or for the next deadline, then
        returns what the failover decided."""
        wake = time.monotonic() + timeout
        due = self.failover.next_deadline_ns()
        if due is not None:
            wake = min(wake, time.monotonic() + max(0.0, (due - now_unix_ns()) / 1e9))
        with self._ready:
            while not (self._restored.waiting or self._corrupted.waiting):
                remaining = wake - time.monotonic()
                if remaining <= 0:
                    break
                self._ready.wait(remaining)
        out: list[Pick | Event] = []
        # The corrupted frame first: it opens its step's wait, which a restored frame that came
        # with it then closes; expired deadlines only after both, so a frame that is here counts.
        corrupted = self._corrupted.recv(timeout=0)
        if corrupted is not None:
            out += self.failover.corrupted(corrupted)
        restored = self._restored.recv(timeout=0)
        if restored is not None:
            out += self.failover.restored(restored)
        return out + self.failover.expire(now_unix_ns())

    def undeclare(self) -> None:
        self._restored.undeclare()
        self._corrupted.undeclare()
