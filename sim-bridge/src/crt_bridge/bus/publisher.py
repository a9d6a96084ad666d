"""A publisher that stamps this node's hop on every message; mirrors ``crt_bus::publisher``."""

from __future__ import annotations

import time

import zenoh

from crt_bridge.bus.clock import now_unix_ns
from crt_bridge.bus.shm import ShmPool
from crt_bridge.bus.wire import Action, Frame


def action_for(frame: Frame, values) -> Action:
    """An Action for ``frame``'s step that carries the frame's hops, so the whole
    observation-to-action loop can be timed hop by hop (the publisher appends the actor's hop)."""
    action = Action(episode=frame.episode, step=frame.step)
    action.action.extend(float(value) for value in values)
    action.hops.extend(frame.hops)
    return action


class HopPublisher:
    """Publishes one key as one named node, stamping the node's hop on every message. With a
    :class:`ShmPool`, messages are copied into shared memory for this host's receivers."""

    def __init__(self, session: zenoh.Session, key: str, node: str, shm: ShmPool | None = None):
        self.key = key
        self.node = node
        self.shm = shm
        # BLOCK: a frame dropped silently inside the transport would break lockstep evaluation;
        # the subscribers' latest-only slots already bound what a slow consumer holds.
        self._publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def publish(self, message: Frame | Action, recv_unix_ns: int) -> None:
        """Appends ``Hop(node, recv_unix_ns, send=now)`` to ``message`` and publishes it."""
        message.hops.add(node=self.node, recv_unix_ns=recv_unix_ns, send_unix_ns=now_unix_ns())
        serialized = message.SerializeToString()
        self._publisher.put(serialized if self.shm is None else self.shm.payload(serialized))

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
