"""``crt-latency``: per-hop latency of the pipeline, from the hop stamps the messages carry.

    crt-latency --key robot/action --duration 60 --out runs/latency

Every node appends ``Hop(node, recv, send)`` to what it forwards (an Action carries its frame's
hops too), so one subscription on the most downstream key sees the whole path. For each message:

- ``<node>``: time inside a node, ``send - recv`` of its hop (for the crt-node: inference and
  conversion; for the source: capture to publish);
- ``<a> -> <b>``: transfer between consecutive nodes, ``b.recv - a.send``;
- ``<last> -> crt-latency``: the final transfer, to this tool's own receive time (named after the
  receiver: ``-> sim-bridge`` where crt-eval's bridge times the actions it gets back);
- ``loop``: from the first node's send (the observation leaving the simulator) to this tool's
  receive (the action arriving back).

Reports p50/p90/p99/max per segment as a Markdown table, JSON and CSV, and a histogram PNG.
Stamps from different processes share the system clock; on one host that is exact enough for
milliseconds, across hosts it needs synchronised clocks (PTP/chrony).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from crt_bridge import keys
from crt_bridge.bus import LatestSubscriber, add_bus_arguments, open_session_from_args
from crt_bridge.validate import decode_action, decode_frame

TOOL = "crt-latency"


class HopLatencies:
    """Collects per-segment samples (milliseconds), at most ``max_samples`` per segment.
    ``receiver`` names the node whose receive time closes each message's path (this tool, or the
    simulator bridge when it times the actions it gets back)."""

    def __init__(self, max_samples: int = 100_000, receiver: str = TOOL):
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=TOOL, description=__doc__.split("\n\n")[0])
    parser.add_argument("--key", default=keys.ACTION, help="the most downstream key of the run")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds to listen")
    parser.add_argument("--count", type=int, help="stop after this many messages")
    parser.add_argument("--out", type=Path, default=Path("runs/latency"))
    add_bus_arguments(parser)
    args = parser.parse_args(argv)

    decode = decode_action if args.key == keys.ACTION else decode_frame
    latencies = HopLatencies()
    session = open_session_from_args(args)
    try:
        subscriber = LatestSubscriber(session, args.key, decode)
        deadline = time.monotonic() + args.duration
        while time.monotonic() < deadline and (args.count is None or latencies.messages < args.count):
            received = subscriber.recv(timeout=max(0.0, deadline - time.monotonic()))
            if received is not None:
                latencies.add(received.message.hops, received.recv_unix_ns)
    finally:
        session.close()
    rows = write_report(latencies, args.out)
    print(markdown(rows))
    print(
        f"{TOOL}: {latencies.messages} messages, dropped {subscriber.stats.dropped} while busy, report in {args.out}",
        file=sys.stderr,
    )
    return 0 if latencies.messages else 1


if __name__ == "__main__":
    sys.exit(main())
