"""A TCP relay that delays both directions of every stream it carries as ``tc netem delay D J``
would, for kernels without ``sch_netem`` (``bench/wire_faults.py`` runs one in each node's network
namespace, between the node and the router).

    ip netns exec NS .venv/bin/python bench/delay_relay.py --listen 127.0.0.1:7447 \
        --upstream 10.77.255.1:7447 --delay-ms 50 --jitter-ms 50 --seed 0 --stats relay.json

How netem's jitter looks to a TCP stream: netem delays every packet by its own draw in
[D - J, D + J] (uniform: no distribution table), so packets overtake each other, and TCP, which
hands bytes to the reader only in order, releases a byte once every packet up to it has come. The
byte stream a reader sees is therefore released at ``max(previous release, arrival + draw)``: that is
what this relay does, per chunk read (a read of n bytes is ceil(n / MSS) packets arriving at once;
its release is its arrival plus the largest of their draws, drawn at once as ``lo + (hi - lo) *
u ** (1 / packets)``; then the running maximum keeps the order). What it cannot do is make the delay
part of the TCP round trip: the sender's TCP talks to the relay, a hop away, and sees the delay only
as back-pressure when the relay is full.

Bounded: each direction of a stream holds its bytes in a ring of ``--max-held-bytes``, allocated
(and so resident) when the stream opens; when full it stops reading, so the sender's TCP window
closes (back-pressure, no growth). At most ``--max-connections`` streams at once.
Seeded: direction d of the k-th stream draws from ``random.Random(f"{seed}/{k}/{d}")``. It stops by
itself after ``--max-seconds``, and on SIGTERM or SIGINT; its statistics (``--stats``, JSON: per
direction the chunks, bytes, the delay each chunk was given and the delay it had when written out,
as 1 ms histograms, and the most it held) are rewritten every few seconds and on exit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import socket
import sys
import threading
import time
from collections import deque
from pathlib import Path

# An Ethernet TCP segment's payload: the relay's unit of one netem draw.
MSS = 1448
# Histogram bins of 1 ms; the last one holds everything at or over it.
HISTOGRAM_MS = 5000
DIRECTIONS = ("up", "down")  # up: the node's bytes to the router; down: the router's to the node


class Delays:
    """The seeded draws of one direction."""

    def __init__(self, delay_s: float, jitter_s: float, seed: str):
        self.low, self.high = max(0.0, delay_s - jitter_s), delay_s + jitter_s
        self.rng = random.Random(seed)

    def last_of(self, packets: int) -> float:
        """The largest of ``packets`` uniform draws in [low, high] (when the last of them arrives)."""
        return self.low + (self.high - self.low) * self.rng.random() ** (1.0 / packets)


class Tally:
    """What one direction did, over every stream: counts, the most held, and two delay histograms."""

    def __init__(self):
        self.lock = threading.Lock()
        self.chunks = self.bytes = self.held_max = self.full_waits = 0
        self.given = [0] * (HISTOGRAM_MS + 1)  # the delay drawn for a chunk (release - arrival)
        self.had = [0] * (HISTOGRAM_MS + 1)  # arrival -> written out (the draw plus a blocked send)

    def record(self, size: int, given_s: float, had_s: float) -> None:
        with self.lock:
            self.chunks += 1
            self.bytes += size
            self.given[min(HISTOGRAM_MS, int(given_s * 1e3))] += 1
            self.had[min(HISTOGRAM_MS, int(had_s * 1e3))] += 1

    def held(self, held: int) -> None:
        with self.lock:
            self.held_max = max(self.held_max, held)

    def snapshot(self) -> dict:
        with self.lock:
            return {"chunks": self.chunks, "bytes": self.bytes, "held_max_bytes": self.held_max,
                    "full_waits": self.full_waits, "given_ms": histogram_summary(self.given),
                    "had_ms": histogram_summary(self.had), "given_histogram_ms": compact(self.given)}


def histogram_summary(bins: list[int]) -> dict:
    """Percentiles (the bin's lower edge, ms) and the mean of a 1 ms histogram."""
    total = sum(bins)
    if not total:
        return {"n": 0}
    out = {"n": total, "mean": sum((ms + 0.5) * n for ms, n in enumerate(bins)) / total}
    for name, q in (("p50", 0.5), ("p90", 0.9), ("p99", 0.99), ("max", 1.0)):
        rank, seen = math.ceil(q * total), 0
        for ms, n in enumerate(bins):
            seen += n
            if seen >= rank:
                out[name] = ms
                break
    out["min"] = next(ms for ms, n in enumerate(bins) if n)
    return out


def compact(bins: list[int]) -> dict[str, int]:
    return {str(ms): n for ms, n in enumerate(bins) if n}


class Pipe:
    """One direction of one stream: reads ``src`` as bytes come into a ring of ``size`` bytes,
    allocated (and so resident) up front, holds each chunk until its release time, writes the chunks
    to ``dst`` in order. A chunk never wraps (a read takes at most the free run up to the ring's
    end); a full ring stops the reading."""

    def __init__(self, src: socket.socket, dst: socket.socket, delays: Delays, size: int, tally: Tally,
                 broken: threading.Event):
        self.src, self.dst, self.delays, self.tally = src, dst, delays, tally
        self.broken = broken  # set by either direction on an error: the whole stream goes
        self.ring = memoryview(bytearray(size))
        self.queue: deque[tuple[float, float, int, int]] = deque()  # (release, arrival, start, length)
        self.head = 0  # where the next read goes
        self.held = 0
        self.eof = False
        self.last_release = 0.0
        self.ready = threading.Condition()

    def _room(self) -> tuple[int, int]:
        """Where the next read may go and how many bytes it may take: the free run after the newest
        chunk, or from the ring's start when that run is used up (0 bytes: the ring is full)."""
        if not self.queue:
            self.head = 0
            return 0, len(self.ring)
        tail = self.queue[0][2]  # the oldest chunk's start
        if self.head > tail:  # held: [tail, head)
            if self.head < len(self.ring):
                return self.head, len(self.ring) - self.head
            return 0, tail
        return self.head, tail - self.head  # held: [tail, end) and [0, head)

    def read(self) -> None:
        try:
            while not self.broken.is_set():
                with self.ready:
                    start, room = self._room()
                    if not room:
                        with self.tally.lock:
                            self.tally.full_waits += 1
                    while not room and not self.broken.is_set():
                        self.ready.wait(0.5)
                        start, room = self._room()
                if self.broken.is_set():
                    break
                length = self.src.recv_into(self.ring[start:start + min(room, 65536)])
                arrival = time.monotonic()
                if not length:
                    break
                release = max(self.last_release, arrival + self.delays.last_of(math.ceil(length / MSS)))
                self.last_release = release
                with self.ready:
                    self.queue.append((release, arrival, start, length))
                    self.head = start + length
                    self.held += length
                    self.tally.held(self.held)
                    self.ready.notify_all()
        except OSError:
            self.broken.set()
        finally:
            with self.ready:
                self.eof = True
                self.ready.notify_all()

    def write(self) -> None:
        try:
            while not self.broken.is_set():
                with self.ready:
                    while not self.queue and not self.eof and not self.broken.is_set():
                        self.ready.wait(0.5)
                    if not self.queue:
                        break
                    release, arrival, start, length = self.queue[0]
                wait = release - time.monotonic()
                if wait > 0 and self.broken.wait(wait):
                    break
                self.dst.sendall(self.ring[start:start + length])
                self.tally.record(length, release - arrival, time.monotonic() - arrival)
                with self.ready:
                    self.queue.popleft()
                    self.held -= length
                    self.ready.notify_all()
            if not self.broken.is_set():
                self.dst.shutdown(socket.SHUT_WR)  # the sender closed its side: so does the relay, once drained
        except OSError:
            self.broken.set()


class Relay:
    def __init__(self, args):
        self.args = args
        self.tallies = {direction: Tally() for direction in DIRECTIONS}
        self.streams = self.refused = self.upstream_failures = 0
        self.open_streams: set[int] = set()
        self.lock = threading.Lock()
        self.started = time.monotonic()

    def serve(self, listener: socket.socket, deadline: float) -> None:
        listener.settimeout(0.5)
        while time.monotonic() < deadline:
            try:
                client, _ = listener.accept()
            except TimeoutError:
                continue
            with self.lock:
                if len(self.open_streams) >= self.args.max_connections:
                    self.refused += 1
                    client.close()
                    continue
                index = self.streams
                self.streams += 1
                self.open_streams.add(index)
            threading.Thread(target=self.carry, args=(index, client), daemon=True).start()

    def carry(self, index: int, client: socket.socket) -> None:
        args = self.args
        try:
            try:
                upstream = socket.create_connection(args.upstream, timeout=5)
            except OSError:
                with self.lock:
                    self.upstream_failures += 1
                client.close()
                return
            upstream.settimeout(None)
            for sock in (client, upstream):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            broken = threading.Event()
            pipes = [Pipe(src, dst, Delays(args.delay_ms / 1e3, args.jitter_ms / 1e3, f"{args.seed}/{index}/{d}"),
                          args.max_held_bytes, self.tallies[d], broken)
                     for d, src, dst in (("up", client, upstream), ("down", upstream, client))]
            threads = [threading.Thread(target=job, daemon=True) for pipe in pipes for job in (pipe.read, pipe.write)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
            for sock in (client, upstream):
                sock.close()
        finally:
            with self.lock:
                self.open_streams.discard(index)

    def stats(self) -> dict:
        args = self.args
        with self.lock:
            streams = {"streams": self.streams, "open": len(self.open_streams), "refused": self.refused,
                       "upstream_failures": self.upstream_failures}
        return {"listen": f"{args.listen[0]}:{args.listen[1]}", "upstream": f"{args.upstream[0]}:{args.upstream[1]}",
                "delay_ms": args.delay_ms, "jitter_ms": args.jitter_ms, "seed": args.seed, "mss": MSS,
                "max_held_bytes": args.max_held_bytes, "pid": os.getpid(),
                "seconds": round(time.monotonic() - self.started, 1), **streams,
                **{direction: tally.snapshot() for direction, tally in self.tallies.items()}}

    def write_stats(self) -> None:
        if self.args.stats is None:
            return
        partial = self.args.stats.with_suffix(".partial")
        partial.write_text(json.dumps(self.stats()) + "\n")
        partial.replace(self.args.stats)


def endpoint(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, not {text!r}")
    return host, int(port)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--listen", type=endpoint, required=True, help="HOST:PORT the node connects to")
    parser.add_argument("--upstream", type=endpoint, required=True, help="HOST:PORT of the router")
    parser.add_argument("--delay-ms", type=float, default=50.0)
    parser.add_argument("--jitter-ms", type=float, default=50.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-held-bytes", type=int, default=4 << 20, help="the ring of each direction of a stream")
    parser.add_argument("--max-connections", type=int, default=8)
    parser.add_argument("--max-seconds", type=float, default=3600.0, help="the relay stops by itself after this")
    parser.add_argument("--stats", type=Path, help="JSON statistics, rewritten every --stats-every s and on exit")
    parser.add_argument("--stats-every", type=float, default=5.0)
    args = parser.parse_args()
    if args.delay_ms < 0 or args.jitter_ms < 0 or args.max_held_bytes < MSS:
        parser.error("--delay-ms and --jitter-ms must be >= 0 and --max-held-bytes at least one MSS")

    relay = Relay(args)
    stop = threading.Event()

    def on_signal(*_):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    listener = socket.create_server(args.listen, reuse_port=False)
    deadline = time.monotonic() + args.max_seconds
    threading.Thread(target=relay.serve, args=(listener, deadline), daemon=True).start()
    print(f"relay ready on {args.listen[0]}:{args.listen[1]} -> {args.upstream[0]}:{args.upstream[1]}", flush=True)
    while not stop.wait(args.stats_every) and time.monotonic() < deadline:
        relay.write_stats()
    relay.write_stats()
    listener.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
