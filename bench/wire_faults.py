"""Faults on the wire: the 30 Hz graph of the router deployment, every node in a network namespace
of its own behind an impaired link (delay, jitter, loss), for minutes; crashes, exact counts per
stage, step order, latency and every process's memory.

    nice -n 19 .venv/bin/python bench/wire_faults.py --minutes 10 \
        --out bench/results/wire-faults-$(date +%F).md          # and wire-faults-DATE.json beside it

Root only (it makes namespaces, veths and nftables rules; ``bench/netfaults.py``). The graph is
``bench/recovery.py``'s router deployment: a Zenoh router from the Python wheel on
``deploy/zenoh/router.json5`` (listener moved to the router's address), every process a client with
``deploy/zenoh/client-of-router.json5`` (``--connect`` moved), both with Zenoh's shared memory off
(``without_shared_memory``: between processes of one machine it would carry the frames past the
wire); the camera (``bench/wire_probes.py
camera``: replayed 128² Meta-World frames on ``robot/cam/raw`` at ``--rate-hz``) -> ``corrupt-node``
-> ``crt-node`` (``--model``) -> ``crt-vla`` (the pixel policy, ``--on-restorer-loss fallback``) ->
actions back to the camera. The router and the observer (``wire_probes.py observer``, which taps
every stage's output and reads health) share the router's namespace; the camera and each node have
their own, linked to the router's by a veth with the impairment on it, both directions.

The impairment (``--impairment``): ``netem`` where the kernel has it (``tc qdisc add dev <veth> root
netem delay 50ms 50ms loss 5%`` on both ends of every link), else ``nft-relay``: the kernel drops
``--loss`` of the packets each way (nftables ``numgen random`` rules, counted) and
``bench/delay_relay.py`` delays each direction by ``--delay-ms`` ± ``--jitter-ms`` in the node's
namespace. ``auto`` (the default) picks netem when it works.

Measured, over the episodes after the warm-up (counts are differences of two quiet readings, see
``wire_probes.py``, so nothing is in flight at either):

- crashes: any process of the run that exits before the end;
- per stage, the node's counters (arrived = accepted + dropped + rejected; corrupt-node: accepted =
  out + failed; crt-node: accepted = out; crt-vla: out + failed = restored + fallback actions) and
  what reached it against what the stage before sent (the publishers block rather than drop, so
  anything unaccounted is a loss nobody counted); and the step ledger from the observer's taps;
- order: at every stage's output (as the router forwards it) and at the camera, (episode, step)
  strictly increasing;
- latency: per wire hop (a sender's send stamp to the receiver's receipt), end to end (the camera's
  send to the action's arrival at the camera);
- the impairment: packets and drops per link and direction; the relays' delays;
- RSS (``VmRSS``) of every process every ``--sample-s``; after ``--warmup-min`` each series must
  stay within ``--tolerance`` of its baseline (``tests/procmem.flatness``).

It stops by itself: a hard limit (``--minutes`` plus the setup's patience) ends it, and on any exit
(a crash, Ctrl-C, SIGTERM, an error) every process is stopped and every namespace deleted.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import netfaults
from netfaults import PORT, ROUTER_ADDRESS, Impairment, Wire
from recovery import CLIENT_CONFIG, ROUTER_CONFIG, ROUTER_PROGRAM, Bus, Nodes, add_graph_arguments, wait_for
from wire_probes import FAILOVER, NODES

from crt_bridge.binaries import profile_of, rust_binary
from crt_bridge.eval.graph import terminate

REPO = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(REPO / "tests"))
from procmem import flatness, status_kib  # noqa: E402
from python_rss import cpu_seconds  # noqa: E402

# The processes with a namespace and an impaired link of their own, in link order.
LINKED = ("camera", "corrupt-node", "crt-node", "crt-vla")
# The graph's own processes (the memory bar is theirs); the rest are this bench's.
GRAPH = ("router", "corrupt-node", "crt-node", "crt-vla")
COUNTED = ("arrived", "accepted", "dropped", "rejected", "out", "failed", *FAILOVER)


class Crash(RuntimeError):
    pass


class TimeLimit(RuntimeError):
    pass


class WireNodes(Nodes):
    """recovery's graph with each node in its namespace (``Wire.exec``) and the router listening on
    the router's address."""

    def __init__(self, args, wire: Wire, bus: Bus, logs: Path, record: Path, router_config: Path):
        super().__init__(args, bus, logs, record)
        self.wire, self.router_config = wire, router_config

    def _argv(self, name: str) -> list[str]:
        if name == "router":
            return self.wire.exec(name) + [sys.executable, "-c", ROUTER_PROGRAM, str(self.router_config),
                                           self.wire.router_endpoint()]
        return self.wire.exec(name) + super()._argv(name)


class Probe:
    """A measuring process (``wire_probes.py``): commands on its stdin, JSON answers on its stdout
    (anything else it prints goes to its log)."""

    def __init__(self, name: str, argv: list[str], log: Path):
        self.name, self.log = name, log
        self.answers: queue.Queue[dict] = queue.Queue()
        with log.open("a") as sink:
            env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1"}
            self.process = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=sink, text=True,
                                            env=env)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        with self.log.open("a") as sink:
            for line in self.process.stdout:
                try:
                    answer = json.loads(line)
                except ValueError:
                    answer = None
                if isinstance(answer, dict) and "event" in answer:
                    self.answers.put(answer)
                else:
                    sink.write(line)

    def send(self, command: str) -> None:
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()

    def expect(self, event: str, patience: float, tick) -> dict:
        """The answer ``event``, calling ``tick()`` every second meanwhile (it raises on a crash)."""
        deadline = time.monotonic() + patience
        while time.monotonic() < deadline:
            tick()
            try:
                answer = self.answers.get(timeout=1.0)
            except queue.Empty:
                continue
            if answer["event"] == event:
                return answer
        raise RuntimeError(f"{self.name}: no {event!r} within {patience:.0f} s (log: {self.log})")

    def stop(self) -> None:
        if self.process.poll() is None:
            try:
                self.send("quit")
                self.process.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait(timeout=5)


class Watch:
    """Every process of the run: whether one exited (a crash, before :meth:`stopping`) and, while
    :attr:`sampling`, their RSS every ``sample_s``."""

    def __init__(self, sample_s: float):
        self.sample_s = sample_s
        self.processes: dict[str, subprocess.Popen] = {}
        self.crashes: list[dict] = []
        self.times_s: list[float] = []
        self.rss_kib: dict[str, list[int]] = {}
        self.started: float | None = None
        self.logs: dict[str, Path] = {}
        self.cpu_start: dict[str, float] = {}
        self.cpu_share: dict[str, float] = {}

    def add(self, name: str, process: subprocess.Popen, log: Path) -> None:
        self.processes[name] = process
        self.logs[name] = log

    def start_sampling(self) -> None:
        self.started = time.monotonic()
        self.rss_kib = {name: [] for name in self.processes}
        self.cpu_start = {name: cpu_seconds(p.pid) for name, p in self.processes.items()}

    def stop_sampling(self) -> None:
        """Ends the sampling; the first call after a start also takes each process's CPU share."""
        if self.started is not None:
            wall = time.monotonic() - self.started
            self.cpu_share = {name: (cpu_seconds(p.pid) - self.cpu_start[name]) / wall
                              for name, p in self.processes.items() if p.poll() is None}
        self.started = None

    def tick(self) -> None:
        for name, process in self.processes.items():
            if process.poll() is not None:
                tail = self.logs[name].read_text(errors="replace")[-2000:] if self.logs[name].exists() else ""
                self.crashes.append({"process": name, "returncode": process.returncode, "log_tail": tail})
                raise Crash(f"{name} exited ({process.returncode}); its log: {self.logs[name]}")
        if self.started is not None:
            elapsed = time.monotonic() - self.started
            if not self.times_s or elapsed >= len(self.times_s) * self.sample_s:
                self.times_s.append(round(elapsed, 1))
                for name, process in self.processes.items():
                    self.rss_kib[name].append(status_kib(process.pid))


def without_shared_memory(config: Path, out: Path) -> Path:
    """A copy of a shipped Zenoh config with shared memory off. On one machine Zenoh hands payloads
    between two processes that both have it (the Python ones here) over /dev/shm, which network
    namespaces do not separate: the frames would bypass the wire. Between hosts there is none."""
    text = config.read_text()
    if "shared_memory: { enabled: false }" in text:  # the shipped router configs: off already
        out.write_text(text)
        return out
    if text.count("transport: {") != 1:
        raise ValueError(f"{config}: expected one `transport: {{` section to add shared_memory to")
    out.write_text(text.replace("transport: {", "transport: {\n    shared_memory: { enabled: false },"))
    return out


def relay_argv(wire: Wire, node: str, args, stats: Path, max_seconds: float) -> list[str]:
    return wire.exec(node) + [
        sys.executable, str(BENCH / "delay_relay.py"), "--listen", f"127.0.0.1:{PORT}",
        "--upstream", f"{ROUTER_ADDRESS}:{PORT}", "--delay-ms", str(args.delay_ms), "--jitter-ms", str(args.jitter_ms),
        "--seed", str(args.seed * 100 + wire.link(node)), "--max-seconds", f"{max_seconds:.0f}", "--stats", str(stats)]


def probe_argv(wire: Wire, role: str, endpoint: str, args) -> list[str]:
    where = "router" if role == "observer" else "camera"
    return wire.exec(where) + [
        sys.executable, str(BENCH / "wire_probes.py"), role, "--connect", endpoint, "--client-config",
        str(args.client_config), "--task", args.task, "--size", str(args.size), "--rate-hz", str(args.rate_hz),
        "--episode-steps", str(args.episode_steps)]


def start_relays(wire: Wire, args, logs: Path, hard_limit_s: float, relays: dict, watch: Watch) -> None:
    """A delay relay in each linked namespace, each stopping by itself after the hard limit."""
    for node in LINKED:
        log = logs / f"relay-{node}.log"
        with log.open("w") as sink:
            relays[node] = subprocess.Popen(relay_argv(wire, node, args, logs / f"relay-{node}.json", hard_limit_s),
                                            stdout=sink, stderr=subprocess.STDOUT)
        watch.add(f"relay {node}", relays[node], log)
    for node in LINKED:
        wait_for(lambda node=node: "relay ready" in (logs / f"relay-{node}.log").read_text(), f"the relay of {node}",
                 30)


def stop_all(probes: dict[str, Probe], nodes: WireNodes | None, relays: dict[str, subprocess.Popen]) -> None:
    """The probes, the nodes (crt-vla first, the router last), then the relays (which write their
    statistics on SIGTERM)."""
    for probe in probes.values():
        probe.stop()
    if nodes is not None:
        for name in reversed(list(nodes.processes)):
            terminate(nodes.processes[name])
    for relay in relays.values():
        if relay.poll() is None:
            relay.terminate()
    for relay in relays.values():
        try:
            relay.wait(timeout=10)
        except subprocess.TimeoutExpired:
            relay.kill()


def measure(args, method: str, logs: Path, hard_limit_s: float) -> dict:
    """Builds the wire, runs the graph on it, tears both down; returns what was measured (also the
    part measured before a crash, with the crash)."""
    impairment = Impairment(args.delay_ms, args.jitter_ms, args.loss)
    args.client_config = without_shared_memory(args.client_config, logs / "client.json5")
    router_config = without_shared_memory(ROUTER_CONFIG, logs / "router.json5")
    wire = Wire(list(LINKED), impairment, method)
    watch = Watch(args.sample_s)
    out: dict = {"method": method, "namespaces": wire.tag, "logs": str(logs)}
    relays: dict[str, subprocess.Popen] = {}
    probes: dict[str, Probe] = {}
    nodes = None
    with wire:
        try:
            if wire.relayed:
                start_relays(wire, args, logs, hard_limit_s, relays, watch)
            host = "127.0.0.1" if wire.relayed else ROUTER_ADDRESS
            bus = Bus(router=True, port=PORT, client_config=args.client_config, host=host)
            nodes = WireNodes(args, wire, bus, logs, logs / "crt-vla.jsonl", router_config)
            nodes.start("router")
            watch.add("router", nodes.processes["router"], logs / "router.log")
            wait_for(lambda: nodes.ready("router"), "router ready line in its log", 60)
            probes["observer"] = Probe("observer", probe_argv(wire, "observer", wire.router_endpoint(), args),
                                       logs / "observer.log")
            watch.add("observer", probes["observer"].process, logs / "observer.log")
            for name in NODES:
                nodes.start(name)
                watch.add(name, nodes.processes[name], logs / f"{name}.log")
            probes["camera"] = Probe("camera", probe_argv(wire, "camera", bus.endpoint, args), logs / "camera.log")
            watch.add("camera", probes["camera"].process, logs / "camera.log")
            camera, observer = probes["camera"], probes["observer"]
            for probe in (observer, camera):
                probe.expect("ready", 300, watch.tick)

            print("warming up (until actions flow) ...", file=sys.stderr, flush=True)
            camera.send(f"warm-up {args.setup_patience_s}")
            out["warm_up_s"] = camera.expect("warm", args.setup_patience_s + 30, watch.tick)["seconds"]
            observer.send("mark")
            out["mark"] = observer.expect("marked", 120, watch.tick)
            for name in NODES:
                if not (out["mark"]["health"].get(name) or {}).get("out"):
                    raise RuntimeError(f"{name} sent nothing in the warm-up (its log: {logs / name}.log)")
            print(f"measuring {args.minutes:g} min (logs: {logs})", file=sys.stderr, flush=True)
            watch.start_sampling()
            out["load_start"] = os.getloadavg()
            camera.send(f"run {60 * args.minutes}")
            out["ran"] = camera.expect("ran", 60 * args.minutes + 120, watch.tick)
            watch.stop_sampling()
            out["load_end"] = os.getloadavg()
            observer.send(f"end {logs / 'observer.json'}")
            out["end"] = observer.expect("ended", 180, watch.tick)
            out["observed"] = json.loads((logs / "observer.json").read_text())
            camera.send(f"report {logs / 'camera.json'}")
            camera.expect("reported", 60, watch.tick)
            out["camera"] = json.loads((logs / "camera.json").read_text())
            out["health_pids"] = {name: {"pid": nodes.processes[name].pid,
                                         "health_pid": (out["observed"]["health"].get(name) or {}).get("pid")}
                                  for name in NODES}
        except (RuntimeError, KeyboardInterrupt) as stop:  # a crash, the time limit, Ctrl-C, SIGTERM, a wait
            out["stopped_early"] = f"{type(stop).__name__}: {stop}"
        finally:
            # Nothing interrupts the teardown: no alarm, and Ctrl-C / SIGTERM wait until it is done.
            signal.alarm(0)
            held = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
            watch.stop_sampling()
            stop_all(probes, nodes, relays)
            try:
                out["links"] = wire.counters()
            except netfaults.WireError as err:
                out["links_error"] = str(err)
            wire.teardown()
            for sig, handler in held.items():
                signal.signal(sig, handler)
    out["relays"] = {node: json.loads(path.read_text()) for node in relays
                     if (path := logs / f"relay-{node}.json").exists()}
    out["crashes"] = watch.crashes
    out["rss"] = {"t_s": watch.times_s, "kib": watch.rss_kib}
    out["cpu_share"] = watch.cpu_share
    return out


def window(mark: dict, end: dict) -> dict[str, dict[str, int]]:
    """Per node, what its counters did between the two quiet readings."""
    return {node: {key: end[node][key] - mark[node].get(key, 0) for key in COUNTED if key in end[node]}
            for node in NODES if end.get(node) and mark.get(node)}


def account(result: dict) -> dict:
    """The accounting: per stage the node's identities and what reached it against what was sent to
    it; the step ledger; the order checks."""
    w = window(result["mark"]["health"], result["observed"]["health"])
    taps, actions_here = result["observed"]["taps"], result["camera"]["actions"]
    published = {int(e): n for e, n in result["ran"]["published"].items()}
    P = sum(published.values())
    c, r, v = w["corrupt-node"], w["crt-node"], w["crt-vla"]
    def settled(x: dict) -> bool:
        return x["arrived"] == x["accepted"] + x["dropped"] + x["rejected"]

    subscribed = "arrived = accepted + dropped + rejected"
    stages = [
        {"stage": "corrupt-node", "sent_to_it": P, **c,
         "identities": {subscribed: settled(c), "accepted = out + failed": c["accepted"] == c["out"] + c["failed"]}},
        {"stage": "crt-node", "sent_to_it": c["out"], **r,
         "identities": {subscribed: settled(r), "accepted = out": r["accepted"] == r["out"]}},
        {"stage": "crt-vla", "sent_to_it": c["out"] + r["out"], **v,
         "identities": {subscribed: settled(v), "out + failed = restored + fallback actions":
                        v["out"] + v["failed"] == v.get("restored_frames", 0) + v.get("fallback_frames", 0)}},
        {"stage": "camera (actions)", "sent_to_it": v["out"], "arrived": actions_here["count"], "identities": {}},
    ]
    for stage in stages:
        stage["unaccounted"] = stage["sent_to_it"] - stage["arrived"]
    observed = {"raw": P, "corrupted": c["out"], "restored": r["out"], "actions": v["out"]}
    taps_rows = [{"tap": name, "sent": sent, "seen": taps[name]["count"], "unaccounted": sent - taps[name]["count"]}
                 for name, sent in observed.items()]

    def steps(tap: dict, key: str = "steps") -> set[tuple[int, int]]:
        return {(int(e), s) for e, ss in tap[key].items() for s in ss}

    sent = {(e, s) for e, n in published.items() for s in range(n)}
    corrupted, restored = steps(taps["corrupted"]), steps(taps["restored"])
    acted, acted_restored = steps(taps["actions"]), steps(taps["actions"], "through_crt_node")
    ledger = {
        "published": len(sent),
        "not corrupted (corrupt-node dropped, rejected or failed)": len(sent - corrupted),
        "corrupted, not restored (crt-node dropped or rejected)": len(corrupted - restored),
        "acted on restored frames": len(acted_restored),
        "acted on corrupted frames (fallback)": len(acted - acted_restored),
        "no action": len(sent - acted),
        "steps seen that were never published": len((corrupted | restored | acted) - sent),
    }
    checks = {
        "P - |corrupted| = corrupt-node dropped + rejected + failed":
            len(sent - corrupted) == c["dropped"] + c["rejected"] + c["failed"],
        "|corrupted| - |restored| = crt-node dropped + rejected":
            len(corrupted - restored) == r["dropped"] + r["rejected"],
        "restored actions = crt-vla restored_frames": len(acted_restored) == v.get("restored_frames"),
        "fallback actions = crt-vla fallback_frames": len(acted - acted_restored) == v.get("fallback_frames"),
        "every step seen was published": not ((corrupted | restored | acted) - sent),
    }
    order = {name: {"count": tap["count"], "older_after_newer": tap["regressions"], "repeats": tap["repeats"]}
             for name, tap in {**taps, "actions at the camera": actions_here}.items()}
    exact = (all(all(s["identities"].values()) and s["unaccounted"] == 0 for s in stages)
             and all(t["unaccounted"] == 0 for t in taps_rows) and all(checks.values()))
    return {"window": w, "published": P, "stages": stages, "taps": taps_rows, "ledger": ledger, "ledger_checks": checks,
            "order": order, "exact": exact,
            "in_order": all(o["older_after_newer"] == 0 and o["repeats"] == 0 for o in order.values())}


def latency(result: dict) -> dict:
    taps, here = result["observed"]["taps"], result["camera"]["actions"]["ms"]
    return {
        "camera -> corrupt-node (wire)": taps["corrupted"]["ms"].get("sim-bridge -> corrupt-node", {"n": 0}),
        "corrupt-node -> crt-node (wire)": taps["restored"]["ms"].get("corrupt-node -> crt-node", {"n": 0}),
        "crt-node -> crt-vla (wire)": taps["actions"]["ms"].get("crt-node -> crt-vla", {"n": 0}),
        "corrupt-node -> crt-vla (wire, fallback actions)": taps["actions"]["ms"].get("corrupt-node -> crt-vla",
                                                                                      {"n": 0}),
        "crt-vla -> camera (wire)": here.get("to here", {"n": 0}),
        "in corrupt-node": taps["corrupted"]["ms"].get("in corrupt-node", {"n": 0}),
        "in crt-node": taps["restored"]["ms"].get("in crt-node", {"n": 0}),
        "in crt-vla": taps["actions"]["ms"].get("in crt-vla", {"n": 0}),
        "end to end: camera send -> action at the camera": here.get("from the camera", {"n": 0}),
    }


def memory(result: dict, args) -> dict:
    times, series = result["rss"]["t_s"], result["rss"]["kib"]
    warmup = sum(1 for t in times if t < 60 * args.warmup_min)
    judged = {}
    for name, kib in series.items():
        entry = {"graph": name in GRAPH, "samples": len(kib), "start_mib": kib[0] / 1024 if kib else None,
                 "end_mib": kib[-1] / 1024 if kib else None}
        try:
            j = flatness(kib, warmup, args.tolerance)
        except ValueError as err:
            entry["error"] = str(err)
        else:
            entry.update({"baseline_mib": j.baseline_kib / 1024, "min_mib": j.min_kib / 1024,
                          "max_mib": j.max_kib / 1024, "low": j.low, "high": j.high,
                          "max_deviation": max(-j.low, j.high), "flat": j.flat, "change": kib[-1] / j.baseline_kib - 1})
        judged[name] = entry
    return judged


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="the measured run, after the warm-up")
    parser.add_argument("--impairment", choices=netfaults.METHODS, default="auto")
    parser.add_argument("--delay-ms", type=float, default=50.0)
    parser.add_argument("--jitter-ms", type=float, default=50.0)
    parser.add_argument("--loss", type=float, default=0.05, help="the fraction of packets lost, each direction")
    parser.add_argument("--seed", type=int, default=0, help="the relays' delay draws (nft's loss draws are not seeded)")
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--episode-steps", type=int, default=150)
    add_graph_arguments(parser)
    parser.add_argument("--client-config", type=Path, default=CLIENT_CONFIG)
    parser.add_argument("--profile", choices=("release", "debug"), default="release")
    parser.add_argument("--bin-dir", help="where the Rust nodes are (overrides --profile)")
    parser.add_argument("--sample-s", type=float, default=5.0)
    parser.add_argument("--warmup-min", type=float, default=1.0, help="RSS samples ignored at the start of the run")
    parser.add_argument("--tolerance", type=float, default=0.05)
    parser.add_argument("--setup-patience-s", type=float, default=300.0,
                        help="for the nodes to start and restored actions to flow")
    parser.add_argument("--out", type=Path, help="the markdown report; the raw JSON goes beside it")
    args = parser.parse_args()
    if not (0 <= args.loss < 1 and args.delay_ms >= 0 and 0 <= args.jitter_ms and args.minutes > 0):
        parser.error("--loss in [0, 1), --delay-ms and --jitter-ms >= 0, --minutes > 0")
    method = netfaults.resolve(args.impairment)
    if (why := netfaults.problem(method)) is not None:
        print(f"wire_faults: cannot build the {method} wire here: {why}", file=sys.stderr)
        return 2
    swept = netfaults.sweep_stale()
    if swept:
        print(f"removed the namespaces of an earlier run that did not end: {', '.join(swept)}", file=sys.stderr)

    # Stops by itself: past the limit, the alarm ends the run (and the teardown follows).
    hard_limit_s = 60 * args.minutes + args.setup_patience_s + 300

    def on_alarm(*_):
        raise TimeLimit(f"the hard limit of {hard_limit_s:.0f} s")

    def on_term(*_):
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGALRM, on_alarm)
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.alarm(int(hard_limit_s))
    logs = Path(tempfile.mkdtemp(prefix="crt-wire-faults-"))
    started = time.monotonic()
    try:
        measured = measure(args, method, logs, hard_limit_s)
    finally:
        signal.alarm(0)
    result = {
        "command": " ".join(["nice -n 19 .venv/bin/python bench/wire_faults.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d"), "impairment": {"method": method, "asked": args.impairment,
                                                          "delay_ms": args.delay_ms, "jitter_ms": args.jitter_ms,
                                                          "loss": args.loss, "seed": args.seed},
        "minutes": args.minutes, "rate_hz": args.rate_hz, "task": args.task, "size": args.size,
        "corruption": args.corruption, "model": _repo_relative(args.model), "policy": _repo_relative(args.policy_path),
        "deadline_periods": args.deadline_periods,
        "profile": profile_of(rust_binary("crt-node", args.bin_dir, args.profile)),
        "machine": f"{socket.gethostname()} {os.cpu_count()} CPUs", "nice": os.nice(0),
        "warmup_min": args.warmup_min, "sample_s": args.sample_s, "tolerance": args.tolerance,
        "wall_s": round(time.monotonic() - started, 1), **measured,
    }
    health = [measured.get(reading, {}).get("health", {}) for reading in ("mark", "observed")]
    if "stopped_early" not in measured and all(h.get(node) for h in health for node in NODES):
        result["accounting"] = account(result)
        result["latency_ms"] = latency(result)
    result["memory"] = memory(result, args)
    result["verdict"] = verdict(result)
    report = render(result)
    print(report)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report)
        slim = {k: v for k, v in result.items() if k not in ("observed", "camera")}
        actions = result.get("camera", {}).get("actions", {})
        slim["camera"] = {"actions": {k: v for k, v in actions.items() if k not in ("steps", "through_crt_node")}}
        slim["observed"] = {"health": result.get("observed", {}).get("health"),
                            "taps": {n: {k: v for k, v in t.items() if k not in ("steps", "through_crt_node")}
                                     for n, t in result.get("observed", {}).get("taps", {}).items()}}
        args.out.with_suffix(".json").write_text(json.dumps(slim, indent=1) + "\n")
    print(f"logs: {logs}", file=sys.stderr)
    return 1 if False in result["verdict"].values() else 0


def verdict(result: dict) -> dict[str, bool | None]:
    """Each bar: met, not met, or None where the run cannot judge it (too few memory samples)."""
    accounting = result.get("accounting", {})
    graph_memory = [m for name, m in result["memory"].items() if name in GRAPH or name.startswith("relay")]
    links = result.get("links", {})
    flat = None if not graph_memory or any("error" in m for m in graph_memory) else all(m["flat"] for m in graph_memory)
    return {
        "ran to the end": "stopped_early" not in result,
        "zero crashes": not result["crashes"],
        "exact counts": bool(accounting.get("exact")),
        "steps in order at every stage": bool(accounting.get("in_order")),
        "memory flat (graph and relays)": flat,
        "packets dropped on every link, each way": bool(links) and all(d["dropped"] > 0 for link in links.values()
                                                                        for d in link.values()),
    }


def _repo_relative(path: Path) -> str:
    return str(path.relative_to(REPO) if path.is_relative_to(REPO) else path)


def _ms(cell: dict) -> str:
    if not cell.get("n"):
        return "| -- | -- | -- | -- | 0 |"
    return f"| {cell['p50']:.0f} | {cell['p90']:.0f} | {cell['p99']:.0f} | {cell['max']:.0f} | {cell['n']} |"


def render(result: dict) -> str:
    imp = result["impairment"]
    how = ("`tc netem` on both ends of every veth" if imp["method"] == "netem" else
           "nftables `numgen random` drops on each node's veth (both hooks, counted) and `bench/delay_relay.py` "
           "in each node's namespace for the delay")
    lines = [
        f"# Faults on the wire: {result['minutes']:g} min at {result['rate_hz']:g} Hz ({result['date']})",
        "",
        f"Command: `{result['command']}` (nice {result['nice']}). Impairment ({imp['method']}, asked "
        f"{imp['asked']}): {Impairment(imp['delay_ms'], imp['jitter_ms'], imp['loss']).describe()} on every "
        f"node's link to the router ({how}; relay seed {imp['seed']}). Graph: the router deployment, each of "
        f"camera, corrupt-node, crt-node and crt-vla in its own network namespace, the router and the observer "
        f"in the router's; {result['size']}² `{result['task']}` frames (rendered once, replayed) -> corrupt-node "
        f"`{result['corruption']}` -> crt-node `{result['model']}` ({result['profile']}) -> crt-vla "
        f"(`{result['policy']}`, `--on-restorer-loss fallback`, deadline {result['deadline_periods']:g} periods). "
        f"Machine: {result['machine']}; load average at the start / end of the run "
        f"{_load(result.get('load_start'))} / {_load(result.get('load_end'))}. Wall {result['wall_s']:.0f} s "
        f"(warm-up {result.get('warm_up_s', 0):.0f} s).",
        "",
        "| bar | met |",
        "|---|---|",
        *(f"| {name} | {'yes' if ok else 'not judged (run too short)' if ok is None else '**NO**'} |"
          for name, ok in result["verdict"].items()),
        "",
    ]
    if "stopped_early" in result:
        lines += [f"**Stopped early:** {result['stopped_early']}.", ""]
    for crash in result["crashes"]:
        lines += [f"**Crash:** {crash['process']} exited with {crash['returncode']}.", ""]
    if "accounting" in result:
        a, ran = result["accounting"], result["ran"]
        lines += [
            f"## Counts (the measured window: {a['published']} frames published in {ran['seconds']:.0f} s, "
            f"{ran['achieved_hz']:.1f} Hz achieved, {ran['late_ticks']} ticks over a period late)",
            "",
            "| stage | sent to it | arrived | unaccounted | dropped (latest-only) | rejected | accepted | out | failed "
            "| identities |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for s in a["stages"]:
            ids = "; ".join(f"{k}: {'yes' if ok else '**NO**'}" for k, ok in s["identities"].items()) or "--"
            lines.append(f"| {s['stage']} | {s['sent_to_it']} | {s['arrived']} | {s['unaccounted']} | "
                         f"{s.get('dropped', '--')} | {s.get('rejected', '--')} | {s.get('accepted', '--')} | "
                         f"{s.get('out', '--')} | {s.get('failed', '--')} | {ids} |")
        v = a["window"]["crt-vla"]
        lines += ["", f"crt-vla: {v.get('restored_frames')} actions from restored frames, {v.get('fallback_frames')} "
                  f"from corrupted frames (their restored frame later than the deadline), "
                  f"{v.get('unanswered_steps')} steps given up, {v.get('restorer_losses')} restorer losses and "
                  f"{v.get('restorer_returns')} returns, {v.get('episodes')} episodes begun.", "",
                  "The observer's taps (each stage's output as the router forwards it):", "",
                  "| tap | sent by the stage | seen | unaccounted |", "|---|---:|---:|---:|",
                  *(f"| {t['tap']} | {t['sent']} | {t['seen']} | {t['unaccounted']} |" for t in a["taps"]),
                  "", "The step ledger (per published step, from the taps):", "", "| steps | n |", "|---|---:|",
                  *(f"| {k} | {n} |" for k, n in a["ledger"].items()), "",
                  "Checks: " + "; ".join(f"{k}: {'yes' if ok else '**NO**'}" for k, ok in a["ledger_checks"].items())
                  + ".", "", "Order ((episode, step) at each stage's output, as it arrived):", "",
                  "| stream | messages | an older step after a newer | repeats |", "|---|---:|---:|---:|",
                  *(f"| {n} | {o['count']} | {o['older_after_newer']} | {o['repeats']} |"
                    for n, o in a["order"].items()),
                  "", "## Latency (ms)", "", "| span | p50 | p90 | p99 | max | n |", "|---|---:|---:|---:|---:|---:|",
                  *(f"| {name} {_ms(cell)}" for name, cell in result["latency_ms"].items()), ""]
    if result.get("links"):
        lines += ["## The impairment", "", "| link | up: packets | up: dropped | down: packets | down: dropped |",
                  "|---|---:|---:|---:|---:|"]
        for node, link in result["links"].items():
            up, down = link["up"], link["down"]
            lines.append(f"| {node} <-> router | {up['packets']} | {up['dropped']} ({_pct(up['rate'])}) | "
                         f"{down['packets']} | {down['dropped']} ({_pct(down['rate'])}) |")
        lines.append("")
    if result.get("relays"):
        lines += ["Relays (the delay each chunk was given, drawn; and arrival to written out, which adds a send "
                  "blocked by the lossy link):", "",
                  "| relay | direction | chunks | MiB | given p50 / p99 / max ms | had p50 / p99 / max ms "
                  "| most held KiB | full | streams |", "|---|---|---:|---:|---|---|---:|---:|---:|"]
        for node, relay in result["relays"].items():
            for d in ("up", "down"):
                x = relay[d]
                given, had = x["given_ms"], x["had_ms"]
                lines.append(f"| {node} | {d} | {x['chunks']} | {x['bytes'] / 2**20:.0f} | "
                             f"{given.get('p50', '--')} / {given.get('p99', '--')} / {given.get('max', '--')} | "
                             f"{had.get('p50', '--')} / {had.get('p99', '--')} / {had.get('max', '--')} | "
                             f"{x['held_max_bytes'] / 1024:.0f} | {x['full_waits']} | {relay['streams']} |")
        lines.append("")
    lines += [f"## Memory (VmRSS every {result['sample_s']:g} s; the first {result['warmup_min']:g} min ignored; "
              f"bar ±{result['tolerance']:.0%} of the baseline, the median of the next five samples)", "",
              "| process | baseline MiB | end MiB | min .. max after warm-up | end vs baseline | flat | CPU |",
              "|---|---:|---:|---|---:|---|---:|"]
    for name, m in result["memory"].items():
        label = f"**{name}**" if m["graph"] else name if name.startswith("relay") else f"{name} (measuring; not judged)"
        cpu = result.get("cpu_share", {}).get(name)
        cpu = "--" if cpu is None else f"{cpu:.0%}"
        if "error" in m:
            lines.append(f"| {label} | -- | -- | {m['error']} | -- | -- | {cpu} |")
            continue
        lines.append(f"| {label} | {m['baseline_mib']:.1f} | {m['end_mib']:.1f} | {m['low']:+.2%} .. {m['high']:+.2%} "
                     f"| {m['change']:+.2%} | {'yes' if m['flat'] else '**NO**'} | {cpu} |")
    if "accounting" in result:
        lines += ["", "## Findings", "", *(f"- {finding}" for finding in findings(result))]
    return "\n".join(lines) + "\n"


def findings(result: dict) -> list[str]:
    """The run in plain words, from its numbers."""
    a, lat, verdict = result["accounting"], result["latency_ms"], result["verdict"]
    w, P = a["window"], a["published"]
    c, r, v = w["corrupt-node"], w["crt-node"], w["crt-vla"]
    out = []
    crashed = ", ".join(f"{x['process']} ({x['returncode']})" for x in result["crashes"])
    out.append("No process exited during the run." if not crashed else f"Exited during the run: {crashed}.")
    exact = "every" if verdict["exact counts"] else "**not** every"
    out.append(f"Counts: {exact} identity and check above holds. Of {P} frames published, corrupt-node's "
               f"latest-only input dropped {c['dropped']} ({c['dropped'] / P:.0%}), crt-node's {r['dropped']} of the "
               f"{r['arrived']} that reached it ({r['dropped'] / max(1, r['arrived']):.0%}), crt-vla's "
               f"{v['dropped']} of {v['arrived']} (corrupted and restored together); {a['ledger']['no action']} "
               f"steps got no action ({a['ledger']['no action'] / P:.0%}), each one counted where it was dropped.")
    order = a["order"]
    worst = sum(o["older_after_newer"] + o["repeats"] for o in order.values())
    out.append("Order: no stage delivered an older step after a newer one, nor a step twice." if not worst else
               f"Order: **{worst}** older or repeated steps: " + ", ".join(
                   f"{n} {o['older_after_newer']} + {o['repeats']}" for n, o in order.items() if o["older_after_newer"]
                   or o["repeats"]) + ".")
    if result.get("links"):
        sent = sum(d["packets"] for link in result["links"].values() for d in link.values())
        lost = sum(d["dropped"] for link in result["links"].values() for d in link.values())
        resent = ("TCP resent them: no frame went missing between two stages, only late" if verdict["exact counts"]
                  else "frames went missing between stages (see unaccounted above)")
        out.append(f"Loss: the impairment dropped {lost} of {sent} packets on the four links ({lost / sent:.2%}); "
                   f"{resent}.")
    hop, e2e = lat["camera -> corrupt-node (wire)"], lat["end to end: camera send -> action at the camera"]
    if hop.get("n") and e2e.get("n"):
        out.append(f"Latency: the camera -> corrupt-node hop (two impaired links) took {hop['p50']:.0f} ms in the "
                   f"median, {hop['p99']:.0f} ms at p99 ({hop['max']:.0f} ms at most); a frame's delay on one link is "
                   "the latest of its packets' draws, near delay + jitter for a frame of many packets, and a lost "
                   f"packet adds TCP's recovery. Camera send -> action back at the camera: {e2e['p50']:.0f} ms median, "
                   f"{e2e['p99']:.0f} ms p99.")
    taps = result["observed"]["taps"]
    detour = [taps[k]["ms"].get("from the camera", {}).get("p50") for k in ("corrupted", "restored")]
    settings = (result["observed"]["health"].get("crt-vla") or {}).get("settings", {})
    acted = v.get("restored_frames", 0) + v.get("fallback_frames", 0)
    if acted and None not in detour:
        out.append(f"crt-vla acted on {v.get('restored_frames', 0)} restored and {v.get('fallback_frames', 0)} "
                   f"corrupted frames ({v.get('fallback_frames', 0) / acted:.0%} fallback; {v.get('restorer_losses')} "
                   f"restorer losses): a restored frame reaches the router {detour[1] - detour[0]:.0f} ms (median) "
                   "after its corrupted one, past the deadline of two frame periods; the period it measures from the "
                   f"corrupted frames' arrivals was {settings.get('frame_period_ms', '?')} ms at the end (deadline "
                   f"{settings.get('loss_deadline_ms', '?')} ms; the camera's is {1e3 / result['rate_hz']:.1f} ms): "
                   "the frames arrive in bunches. Every such step is counted as a fallback.")
    judged = {n: m for n, m in result["memory"].items() if "flat" in m and (m["graph"] or n.startswith("relay"))}
    if judged:
        worst_name, worst_m = max(judged.items(), key=lambda item: item[1]["max_deviation"])
        flat = "all" if all(m["flat"] for m in judged.values()) else "**not** all"
        out.append(f"Memory: {flat} of the graph's processes and relays within ±{result['tolerance']:.0%} of their "
                   f"baseline after the warm-up; the largest deviation {worst_m['max_deviation']:.2%} ({worst_name}).")
    return out


def _load(load) -> str:
    return ", ".join(f"{x:.1f}" for x in load) if load else "--"


def _pct(rate) -> str:
    return "--" if rate is None else f"{100 * rate:.2f} %"


if __name__ == "__main__":
    sys.exit(main())
