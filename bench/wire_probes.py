"""The two measuring processes of ``bench/wire_faults.py``, each run in a network namespace of its
own and driven by the bench over stdin (one command a line; each answer one JSON line on stdout):

- ``camera`` (the sim bridge's seat, in its own namespace, behind an impaired link like every node):
  publishes the replayed Meta-World frames of ``bench/recovery.py`` (``Camera``) on
  ``robot/cam/raw`` and takes the actions that come back. ``warm-up PATIENCE_S``: a warm-up
  episode until restored actions flow, then silence; ``run SECONDS``: episodes of
  ``--episode-steps`` from episode 0 on, at the camera's rate, then silence; ``report PATH``.
- ``observer`` (a client of the router in the router's namespace: on no impaired link, so what it
  sees is what each stage put on the wire, as the router forwards it): taps ``robot/cam/raw``,
  ``robot/cam/corrupted``, ``robot/cam/restored`` and ``robot/action``, and reads the nodes' health.
  ``mark``: once the graph is quiet, the nodes' counters (the start of the measured window);
  ``end PATH``: once quiet again, the counters and every tap, into PATH.

Quiet: two health readings of every node (and the observer's own counts), ``QUIET_GAP_S`` apart,
agree: no frame is in flight, so every counter difference between two quiet readings is exact.
Only the measured episodes are tapped (the warm-up's id is ``WARM_UP_EPISODE``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import threading
import time
from array import array
from pathlib import Path

from recovery import CLIENT_CONFIG, MAX_STEPS, WARM_UP_EPISODE, Camera, Stage, render_episode, wait_for

from crt_bridge.bus import keys, now_unix_ns, open_session
from crt_bridge.bus.health import read_health
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_action, decode_frame

NODES = ("corrupt-node", "crt-node", "crt-vla")
# crt-vla's failover counts, kept with its message counters.
FAILOVER = ("restored_frames", "fallback_frames", "unanswered_steps", "restorer_losses", "restorer_returns",
            "episodes")
QUIET_GAP_S = 1.5
RENDERED_STEPS = 150


def say(event: str, **fields) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


def summary(samples) -> dict:
    """n, mean and percentiles of a series of ms."""
    values = sorted(samples)
    if not values:
        return {"n": 0}

    def q(p: float) -> float:
        return values[min(len(values) - 1, int(p * len(values)))]

    return {"n": len(values), "mean": statistics.fmean(values), "p50": q(0.5), "p90": q(0.9), "p99": q(0.99),
            "max": values[-1], "min": values[0]}


class Tap:
    """Every message of the measured episodes on one key, as it arrives here: how many, whether
    their (episode, step) only ever grew (a repeat or an older step after a newer one is counted),
    which steps came (and whether through crt-node), and the times their hops carry (ms):
    ``A -> B`` the wire from A's send to B's receipt, ``in B`` B's own time, ``to here`` the last
    hop's send to the arrival here, ``from the camera`` the camera's send to the arrival here."""

    def __init__(self, session, key: str, decode):
        self.key, self.decode = key, decode
        self.count = self.regressions = self.repeats = self.rejected = 0
        self.newest: tuple[int, int] | None = None
        self.steps: dict[int, bytearray] = {}  # per episode, per step: 0 not come, 1 come, 2 come through crt-node
        self.ms: dict[str, array] = {}
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        arrived = now_unix_ns()
        try:
            message = self.decode(sample.payload.to_bytes(), DEFAULT_LIMITS)
        except Rejection:
            with self._lock:
                self.rejected += 1
            return
        if message.episode >= WARM_UP_EPISODE or message.step >= MAX_STEPS:
            return
        at, hops = (message.episode, message.step), message.hops
        with self._lock:
            self.count += 1
            if self.newest is not None and at <= self.newest:
                if at == self.newest:
                    self.repeats += 1
                else:
                    self.regressions += 1
            self.newest = at if self.newest is None else max(self.newest, at)
            flags = self.steps.setdefault(message.episode, bytearray(MAX_STEPS))
            flags[message.step] = 2 if any(hop.node == "crt-node" for hop in hops) else 1
            if hops:
                self._add("to here", arrived - hops[-1].send_unix_ns)
                self._add("from the camera", arrived - hops[0].send_unix_ns)
                self._add(f"in {hops[-1].node}", hops[-1].send_unix_ns - hops[-1].recv_unix_ns)
            if len(hops) >= 2:
                self._add(f"{hops[-2].node} -> {hops[-1].node}", hops[-1].recv_unix_ns - hops[-2].send_unix_ns)

    def _add(self, name: str, ns: int) -> None:
        self.ms.setdefault(name, array("f")).append(ns / 1e6)

    def counts(self) -> tuple[int, int]:
        with self._lock:
            return self.count, self.rejected

    def report(self) -> dict:
        with self._lock:
            steps = {str(e): [s for s, f in enumerate(flags) if f] for e, flags in sorted(self.steps.items())}
            through = {str(e): [s for s, f in enumerate(flags) if f == 2] for e, flags in sorted(self.steps.items())}
            return {"key": self.key, "count": self.count, "regressions": self.regressions, "repeats": self.repeats,
                    "rejected": self.rejected, "steps": steps, "through_crt_node": through,
                    "ms": {name: summary(values) for name, values in self.ms.items()}}


def warm_up(cam: Camera, actions: Stage, patience: float, answered: int = 30) -> None:
    """Until ``answered`` actions of a warm-up episode came back and the newest answers a step of
    the last second: every node is up and every route made. Not restored actions in a row, as
    ``recovery.warm_up`` waits for: with the impairment on, frames arrive in bunches (latest-only
    takes the newest of a bunch) and a restored frame can be later than crt-vla's deadline every
    time. A warm-up episode that reaches MAX_STEPS first is followed by another."""
    deadline = time.monotonic() + patience
    lag = round(1.0 / cam.period)
    for episode in itertools.count(WARM_UP_EPISODE):
        cam.start_episode(episode)

        def state(episode=episode):
            steps = actions.of(episode)
            if len(steps) >= answered and max(steps) >= cam.steps(episode) - lag:
                return "answering"
            return "full" if cam.steps(episode) >= MAX_STEPS else None

        if wait_for(state, "actions flowing", max(1.0, deadline - time.monotonic())) == "answering":
            return


def health_counts(session, node: str) -> dict | None:
    """A node's message counters (and crt-vla's failover counts), or None when it does not answer."""
    try:
        report = read_health(session, node, patience=5)
    except Exception:  # noqa: BLE001 - ask raises when nobody answers in time
        return None
    m = report.messages
    out = {"pid": report.pid, "arrived": m.arrived, "accepted": m.accepted, "dropped": m.dropped,
           "rejected": m.rejected, "out": m.out, "failed": m.failed}
    out.update({key: int(report.settings[key]) for key in FAILOVER if key in report.settings})
    out["latency_ms"] = {s.name: {"p50": s.p50_us / 1e3, "p99": s.p99_us / 1e3} for s in report.latency}
    out["settings"] = dict(report.settings)
    return out


def quiet(session, taps: dict[str, Tap], patience: float) -> tuple[dict, bool, float]:
    """The nodes' counts once two readings ``QUIET_GAP_S`` apart agree (and the taps' counts with
    them); after ``patience`` s, the last reading and False."""
    started = time.monotonic()
    last = None
    while True:
        reading = {node: health_counts(session, node) for node in NODES}
        seen = {name: tap.counts() for name, tap in taps.items()}
        plain = {node: {k: v for k, v in (c or {}).items() if k not in ("latency_ms", "settings")}
                 for node, c in reading.items()}
        if all(reading.values()) and last == (plain, seen):
            return reading, True, time.monotonic() - started
        if time.monotonic() - started > patience:
            return reading, False, time.monotonic() - started
        last = (plain, seen)
        time.sleep(QUIET_GAP_S)


def camera(args) -> None:
    frames = render_episode(args.task, args.size, RENDERED_STEPS, seed=0)
    session = open_session(zenoh_config=str(args.client_config), connect=[args.connect])
    cam = Camera(session, args.task, frames, args.rate_hz)
    warming = Stage(session, keys.ACTION, decode_action)
    actions = Tap(session, keys.ACTION, decode_action)
    cam.start()
    say("ready")
    try:
        for line in sys.stdin:
            command, *rest = line.split()
            if command == "warm-up":
                started = time.monotonic()
                warm_up(cam, warming, patience=float(rest[0]))
                cam.pause()
                warming._subscriber.undeclare()  # its per-step record is the warm-up's only
                say("warm", seconds=time.monotonic() - started)
            elif command == "run":
                seconds, late, started = float(rest[0]), cam.late_ticks, time.monotonic()
                episode = 0
                cam.start_episode(episode)
                while time.monotonic() - started < seconds:
                    if cam.steps(episode) >= args.episode_steps:
                        episode += 1
                        cam.start_episode(episode)
                    time.sleep(0.005)
                cam.pause()
                time.sleep(0.2)  # a frame taken before the pause is published and recorded meanwhile
                published: dict[int, int] = {}
                for e, _ in list(cam.published):
                    if e < WARM_UP_EPISODE:
                        published[e] = published.get(e, 0) + 1
                stamps = sorted(t for (e, _), t in list(cam.published.items()) if e < WARM_UP_EPISODE)
                hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 else 0.0
                say("ran", published={str(e): n for e, n in sorted(published.items())},
                    late_ticks=cam.late_ticks - late, seconds=time.monotonic() - started, achieved_hz=hz)
            elif command == "report":
                Path(rest[0]).write_text(json.dumps({"actions": actions.report()}) + "\n")
                say("reported")
            elif command == "quit":
                break
    finally:
        cam.stop()
        session.close()


def observer(args) -> None:
    session = open_session(zenoh_config=str(args.client_config), connect=[args.connect])
    taps = {"raw": Tap(session, keys.CAM_RAW, decode_frame),
            "corrupted": Tap(session, keys.CAM_CORRUPTED, decode_frame),
            "restored": Tap(session, keys.CAM_RESTORED, decode_frame),
            "actions": Tap(session, keys.ACTION, decode_action)}
    say("ready")
    try:
        for line in sys.stdin:
            command, *rest = line.split()
            if command in ("mark", "end"):
                health, calm, seconds = quiet(session, taps, args.quiet_patience_s)
                if command == "mark":
                    say("marked", health=health, quiet=calm, seconds=seconds)
                else:
                    Path(rest[0]).write_text(json.dumps({"health": health, "quiet": calm, "quiet_s": seconds,
                                                         "taps": {n: t.report() for n, t in taps.items()}}) + "\n")
                    say("ended", quiet=calm, seconds=seconds)
            elif command == "quit":
                break
    finally:
        session.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("role", choices=("camera", "observer"))
    parser.add_argument("--connect", required=True, help="the Zenoh endpoint to connect to")
    parser.add_argument("--client-config", type=Path, default=CLIENT_CONFIG)
    parser.add_argument("--task", default="metaworld/button-press-topdown-v3")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--episode-steps", type=int, default=RENDERED_STEPS)
    parser.add_argument("--quiet-patience-s", type=float, default=60.0)
    args = parser.parse_args()
    if not 1 <= args.episode_steps < MAX_STEPS:
        parser.error(f"--episode-steps must be in [1, {MAX_STEPS})")
    camera(args) if args.role == "camera" else observer(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
