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
import sys
import time
from pathlib import Path

from crt_bridge.bus import LatestSubscriber, add_bus_arguments, keys, open_session_from_args
from crt_bridge.bus.hops import HopLatencies, markdown, write_report
from crt_bridge.bus.validate import decode_action, decode_frame

TOOL = "crt-latency"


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
