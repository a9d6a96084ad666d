"""What the end-to-end tests wait on: conditions with a deadline, never a sleep, and a failure
that says what was awaited and what was seen last. A node's health is asked until its queryable
is reachable (a get before discovery finds no queryable and returns nothing)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

from crt_bridge.bus.health import read_health
from crt_bridge.bus.wire import MessageCounters, NodeHealth


def until(condition: Callable[[], object], awaited: str, patience: float, seen: Callable[[], object] | None = None):
    """Polls ``condition`` until it returns something truthy and returns that; fails after
    ``patience`` seconds with ``awaited`` and what ``seen()`` reports then."""
    deadline = time.monotonic() + patience
    while not (result := condition()):
        if time.monotonic() >= deadline:
            report = f"; seen: {seen()}" if seen is not None else ""
            raise AssertionError(f"awaited {awaited} for {patience:.0f} s{report}")
        time.sleep(0.01)
    return result


def holds_within(condition: Callable[[], object], seconds: float) -> bool:
    """Whether ``condition`` holds within ``seconds``: the patience of one try of a retried step
    (a frame that may meet a route not yet made is sent again), not a failure."""
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def health(session, node: str = "crt-node", patience: float = 20.0) -> NodeHealth:
    """The node's health report (``crt.v1.NodeHealth`` on ``robot/health/<node>``)."""
    return read_health(session, node, patience=patience)


def settled(messages: MessageCounters) -> int:
    """How many of the messages that arrived are dealt with: published, dropped or rejected."""
    return messages.out + messages.dropped + messages.rejected


def idle(report: NodeHealth) -> bool:
    """Every message that reached the node was published, dropped or rejected: none in work."""
    return report.messages.arrived == settled(report.messages)


def health_until(
    session,
    condition: Callable[[NodeHealth], bool],
    awaited: str,
    patience: float,
    node: str = "crt-node",
    process: subprocess.Popen | None = None,
) -> NodeHealth:
    """Asks for health until ``condition(report)`` holds and returns that report. Fails after
    ``patience`` seconds, or as soon as ``process`` (the node) has exited."""
    deadline = time.monotonic() + patience
    while True:
        report = health(session, node)
        if condition(report):
            return report
        if process is not None and process.poll() is not None:
            raise AssertionError(
                f"{node} exited ({process.returncode}) while awaiting {awaited}; last health: {report}"
            )
        if time.monotonic() >= deadline:
            raise AssertionError(f"awaited {awaited} for {patience:.0f} s; last health: {report}")
        time.sleep(0.05)
