"""Per-hop latency from the hop stamps a message carries.

Every node appends ``Hop(node, recv, send)`` to what it forwards (an Action carries its frame's
hops too), so one subscription on the most downstream key sees the whole path. For each message:

- ``<node>``: time inside a node, ``send - recv`` of its hop;
- ``<a> -> <b>``: transfer between consecutive nodes, ``b.recv - a.send``;
- ``<last> -> <receiver>``: the final transfer, to the receiver's own receive time;
- ``loop``: first send to final receive.

Stamps from different processes share the system clock; on one host that is exact enough for
milliseconds, across hosts it needs synchronised clocks (PTP/chrony).
"""

from __future__ import annotations

import csv
import json
from collections import OrderedDict
from pathlib import Path

import numpy as np


class HopLatencies:
    """Collects per-segment samples (milliseconds), at most ``max_samples`` per segment.
    ``receiver`` names the node whose receive time closes each message's path (this tool, or the
    simulator bridge when it times the actions it gets back)."""

    def __init__(self, max_samples: int = 100_000, receiver: str = "crt-latency"):
        self.max_samples = max_samples
        self.receiver = receiver
        self.samples: OrderedDict[str, list[float]] = OrderedDict()
        self.messages = 0
        self.truncated = 0

    def _add(self, segment: str, nanoseconds: int) -> None:
        values = self.samples.setdefault(segment, [])
        if len(values) >= self.max_samples:
            self.truncated += 1
            return
        values.append(nanoseconds / 1e6)

    def add(self, hops, recv_unix_ns: int) -> None:
        """Adds one message's hops, received by this tool at ``recv_unix_ns``."""
        if not hops:
            return
        self.messages += 1
        previous = None
        for hop in hops:
            if previous is not None:
                self._add(f"{previous.node} -> {hop.node}", hop.recv_unix_ns - previous.send_unix_ns)
            self._add(hop.node, hop.send_unix_ns - hop.recv_unix_ns)
            previous = hop
        self._add(f"{previous.node} -> {self.receiver}", recv_unix_ns - previous.send_unix_ns)
        self._add("loop", recv_unix_ns - hops[0].send_unix_ns)

    def absorb(self, other: HopLatencies) -> None:
        """Adds every sample and message of ``other`` (e.g. one condition's into a run's total)."""
        for segment, values in other.samples.items():
            for value in values:
                self._add(segment, int(value * 1e6))
        self.messages += other.messages

    def summary(self) -> list[dict]:
        rows = []
        for segment, values in self.samples.items():
            data = np.asarray(values)
            rows.append(
                {
                    "segment": segment,
                    "count": int(data.size),
                    "p50_ms": float(np.percentile(data, 50)),
                    "p90_ms": float(np.percentile(data, 90)),
                    "p99_ms": float(np.percentile(data, 99)),
                    "max_ms": float(data.max()),
                }
            )
        return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| segment | count | p50 ms | p90 ms | p99 ms | max ms |", "|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(
            f"| {row['segment']} | {row['count']} | {row['p50_ms']:.2f} | {row['p90_ms']:.2f} | "
            f"{row['p99_ms']:.2f} | {row['max_ms']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def write_report(latencies: HopLatencies, out: Path) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    rows = latencies.summary()
    (out / "latency.md").write_text(markdown(rows))
    (out / "latency.json").write_text(json.dumps({"messages": latencies.messages, "segments": rows}, indent=2))
    with (out / "latency.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]) if rows else ["segment"])
        writer.writeheader()
        writer.writerows(rows)
    if rows:
        histogram(latencies, out / "latency.png")
    return rows


def histogram(latencies: HopLatencies, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segments = list(latencies.samples)
    fig, axes = plt.subplots(len(segments), 1, figsize=(7, 1.6 * len(segments)), squeeze=False)
    for axis, segment in zip(axes[:, 0], segments, strict=True):
        values = latencies.samples[segment]
        axis.hist(values, bins=50, color="#3b6ea5")
        axis.set_title(segment, fontsize=9, loc="left")
        axis.tick_params(labelsize=8)
    axes[-1, 0].set_xlabel("milliseconds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
