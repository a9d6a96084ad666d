"""One health shape for every node: ``crt.v1.NodeHealth`` on ``robot/health/<node>``.

The Rust nodes serve it through ``crt_bus::health``; a Python node serves it with
:class:`HealthServer`; anyone reads any node's with :func:`read_health` (asked until the node's
queryable is reachable, see :func:`crt_bridge.bus.query.ask`).
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import zenoh

from crt_bridge.bus import keys
from crt_bridge.bus.query import ask
from crt_bridge.bus.subscriber import SubscriberStats
from crt_bridge.bus.wire import Component, LatencySummary, MessageCounters, NodeHealth

log = logging.getLogger(__name__)


def read_health(session: zenoh.Session, node: str, patience: float = 10.0) -> NodeHealth:
    """The health report of the node called ``node``."""
    return NodeHealth.FromString(ask(session, keys.health(node), patience=patience))


def counters(stats: SubscriberStats, out: int, failed: int = 0) -> MessageCounters:
    """A subscriber's counts plus what the node published and what it failed on."""
    return MessageCounters(
        arrived=stats.arrived,
        accepted=stats.accepted,
        rejected=stats.rejected,
        rejected_by_kind=dict(stats.rejected_by_kind),
        dropped=stats.dropped,
        out=out,
        failed=failed,
    )


def latency_summary(name: str, micros: Iterable[float]) -> LatencySummary:
    """Percentiles of the samples (microseconds); a span with no samples has count 0."""
    data = np.fromiter(micros, dtype=np.float64)
    if data.size == 0:
        return LatencySummary(name=name, count=0)
    p50, p90, p99 = np.percentile(data, [50, 90, 99])
    return LatencySummary(name=name, count=int(data.size), p50_us=int(p50), p90_us=int(p90), p99_us=int(p99),
                          max_us=int(data.max()))


def directory_sha256(path: str | Path) -> str:
    """One hash of a saved checkpoint: every regular file's relative path and bytes, in path order,
    so the same checkpoint gives the same hash wherever it is copied."""
    root = Path(path)
    digest = hashlib.sha256()
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(file.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(file.read_bytes()).digest())
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def component(role: str, ident: str, path: str | Path | None = None) -> Component:
    """A component with its content hash (a file's, or a directory's as :func:`directory_sha256`)."""
    if path is None:
        return Component(role=role, id=ident)
    location = Path(path)
    sha = directory_sha256(location) if location.is_dir() else file_sha256(location) if location.is_file() else ""
    return Component(role=role, id=ident, sha256=sha, path=str(path))


class HealthServer:
    """Answers every query on ``robot/health/<node>`` with what ``report()`` returns, stamped with
    the node's name, program, pid and start time."""

    def __init__(self, session: zenoh.Session, node: str, program: str, report: Callable[[], NodeHealth],
                 started_unix_ns: int):
        self.key = keys.health(node)
        self._identity = NodeHealth(node=node, program=program, pid=os.getpid(), started_unix_ns=started_unix_ns)
        self._report = report
        self.reply_errors = 0
        self._queryable = session.declare_queryable(self.key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        health = self._report()
        health.MergeFrom(self._identity)
        try:
            query.reply(self.key, health.SerializeToString())
        except zenoh.ZError as err:  # the asker may be gone
            self.reply_errors += 1
            log.warning("cannot answer a health query on %s: %s", self.key, err)

    def undeclare(self) -> None:
        self._queryable.undeclare()
