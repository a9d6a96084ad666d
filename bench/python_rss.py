"""The Python nodes' memory over a long run: RSS of every process of the 30 Hz graph, sampled from
``/proc``, judged flat or not after the warm-up, and (``--tracemalloc``) where a growth is allocated.

    nice -n 19 .venv/bin/python bench/python_rss.py --minutes 30 \
        --out bench/results/python-rss-$(date +%F).md          # and python-rss-DATE.json beside it
    nice -n 19 .venv/bin/python bench/python_rss.py --minutes 15 --tracemalloc 60 --snapshots /tmp/snaps

The graph is the real one: ``crt-sim`` (the sim bridge, ``--source sim``, the default) in real-time
mode at ``--rate-hz`` with two ``--size``² cameras (corner2, which the pixel policy reads, and
corner3), episodes back to back, acting on the actions that come back -> ``corrupt-node`` -> ``crt-node``
(``--model``) -> ``crt-vla`` (the shipped pixel policy, on ``robot/cam/restored``). With ``--source
replay`` this script is the camera instead: one scripted-expert episode rendered once and replayed,
as ``bench/recovery.py`` does, each tick a freshly built frame. The Rust nodes are the release build.

Every ``--sample-s`` seconds: ``VmRSS`` and ``RssAnon`` of each process (this script too) and the
load average. After ``--warmup-min`` (default a fifth of the run, as ``tests/test_soak.py``) a
series must stay within ``--tolerance`` of its baseline (:func:`procmem.flatness`: the median of
the first five samples after the warm-up); its slope (least squares over the same samples,
MiB/min) is reported beside it, since 5 % of a 300 MiB torch process hides a slow creep.

``--tracemalloc PERIOD_S``: each Python node runs under a small wrapper (``TRACED``, below; the nodes
themselves are unchanged) that starts ``tracemalloc`` with ``--trace-depth`` frames when the warm-up
ends, and dumps a snapshot every PERIOD_S seconds into ``--snapshots``/<node>/. At the end the first
snapshot is compared with the last, by traceback: the sites whose traced size grew most are in the
report. Tracing costs RSS and CPU itself; a run that judges flatness is one without it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

from crt_node import free_port  # bench/ is on sys.path when run as a script

from crt_bridge.binaries import profile_of, rust_binary
from crt_bridge.bus import HopPublisher, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import build_frame
from crt_bridge.bus.health import read_health

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from procmem import flatness  # noqa: E402

CAMERAS = ["corner2", "corner3"]
PYTHON_NODES = ("crt-sim", "crt-vla")
# The nodes whose health is read at the start and the end of the measured window.
HEALTHY = ("crt-vla", "crt-node", "corrupt-node")
MODULES = {"crt-sim": "crt_bridge.sim.node", "crt-vla": "crt_bridge.vla.node"}
# One replayed episode's length (steps); crt-vla resets its policy at every episode's first frame.
REPLAY_STEPS = 150
# The wrapper of a traced node (argv: snapshot folder, period s, depth, module, the node's own argv):
# the module runs as ``python -m`` would run it; on SIGUSR1 (sent when the warm-up ends: tracing the
# imports of torch and LeRobot would take minutes) a daemon thread starts tracemalloc and dumps a
# snapshot (and the traced total, one JSON line) every period.
TRACED = """
import json, os, runpy, signal, sys, threading, time, tracemalloc
out, period, depth, module = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
go = threading.Event()
signal.signal(signal.SIGUSR1, lambda *_: go.set())
def dump():
    go.wait()
    tracemalloc.start(depth)
    started = time.monotonic()
    while True:
        time.sleep(period)
        elapsed = time.monotonic() - started
        tracemalloc.take_snapshot().dump(os.path.join(out, f"{elapsed:08.1f}.snap"))
        current, peak = tracemalloc.get_traced_memory()
        with open(os.path.join(out, "traced.jsonl"), "a") as log:
            log.write(json.dumps({"t_s": elapsed, "traced": current, "peak": peak}) + "\\n")
threading.Thread(target=dump, daemon=True, name="tracemalloc-dump").start()
sys.argv = [module, *sys.argv[5:]]
runpy.run_module(module, run_name="__main__", alter_sys=True)
"""
# Frames of no interest in a diff: the tracer's own, the import machinery's, the wrapper's.
IGNORED = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, "<frozen importlib._bootstrap*"),
           tracemalloc.Filter(False, "<unknown>"), tracemalloc.Filter(False, "<string>")]


def status_fields(pid: int) -> dict[str, int]:
    """``VmRSS`` and ``RssAnon`` (kB) of a process."""
    out = {}
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            name, _, value = line.partition(":")
            if name in ("VmRSS", "RssAnon"):
                out[name] = int(value.split()[0])
    return out


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far."""
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def slope_mib_per_min(times_s: list[float], kib: list[int]) -> float:
    """Least-squares slope of a series, MiB per minute."""
    mean_t, mean_v = statistics.fmean(times_s), statistics.fmean(kib)
    covariance = sum((t - mean_t) * (v - mean_v) for t, v in zip(times_s, kib, strict=True))
    return covariance / sum((t - mean_t) ** 2 for t in times_s) * 60 / 1024


class Replay(threading.Thread):
    """``--source replay``: publishes rendered frames at a fixed rate as the sim bridge's real-time
    mode would; a fresh Frame per tick (a reused one keeps every hop it was ever given in its arena)."""

    def __init__(self, session, task: str, size: int, rate_hz: float):
        super().__init__(daemon=True)
        from crt_bridge.sim import make_simulator
        from crt_bridge.sim.expert import MetaWorldExpert

        sim, expert = make_simulator(task, seed=0, width=size, height=size, cameras=CAMERAS), MetaWorldExpert()
        try:
            obs, self.frames = sim.reset(0), []
            for _ in range(REPLAY_STEPS):
                self.frames.append(({c: p.copy() for c, p in obs.images.items()}, list(obs.state)))
                obs = sim.step(expert.action(sim.task, obs.state))
        finally:
            sim.close()
        self.task, self.period = task, 1.0 / rate_hz
        self.publisher = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        self.published = self.late_ticks = 0
        self._halt = threading.Event()

    def run(self) -> None:
        next_tick = time.monotonic()
        while not self._halt.is_set():
            episode, step = divmod(self.published, REPLAY_STEPS)
            images, state = self.frames[step]
            frame = build_frame(task=self.task, instruction="", episode=episode, step=step, seed=0,
                                images=images, state=state)
            self.publisher.publish(frame, now_unix_ns())
            self.published += 1
            next_tick += self.period
            if time.monotonic() > next_tick + self.period:  # not made up: the next frame goes out now
                self.late_ticks += 1
                next_tick = time.monotonic()
            self._halt.wait(max(0.0, next_tick - time.monotonic()))

    def stop(self) -> None:
        self._halt.set()


def node_argv(name: str, args, port: int) -> list[str]:
    bus = ["--zenoh-port", str(port)]
    if name == "corrupt-node":
        return [str(rust_binary(name, profile="release")), "--corruption", args.corruption, "--seed", "0", *bus]
    if name == "crt-node":
        return [str(rust_binary(name, profile="release")), "--model", str(args.model), "--threads", "1", *bus]
    if name == "crt-vla":
        own = ["--policy.path", str(args.policy_path), "--on-restorer-loss", "fallback", *bus]
        if args.vla_latency_out:
            own += ["--latency-out", str(args.vla_latency_out)]
    else:
        cameras = [flag for camera in CAMERAS for flag in ("--camera", camera)]
        own = ["--task", args.task, "--episodes", "1000000", "--mode", "realtime", "--rate-hz", str(args.rate_hz),
               "--width", str(args.size), "--height", str(args.size), *cameras, *bus]
    if args.tracemalloc:
        folder = args.snapshots / name
        folder.mkdir(parents=True, exist_ok=True)
        return [sys.executable, "-c", TRACED, str(folder), str(args.tracemalloc), str(args.trace_depth),
                MODULES[name], *own]
    return [sys.executable, "-m", MODULES[name], *own]


def growth(folder: Path, top: int) -> dict:
    """A traced node's first snapshot against its last: traced totals and the sites (tracebacks,
    innermost frame first) whose size grew most."""
    later = sorted(folder.glob("*.snap"))
    if len(later) < 2:
        return {"error": f"{len(later)} snapshots in {folder}: too few to compare"}
    first = tracemalloc.Snapshot.load(str(later[0])).filter_traces(IGNORED)
    last = tracemalloc.Snapshot.load(str(later[-1])).filter_traces(IGNORED)
    minutes = (float(later[-1].stem) - float(later[0].stem)) / 60
    sites = []
    grown = sorted(last.compare_to(first, "traceback"), key=lambda diff: diff.size_diff, reverse=True)
    for diff in grown[:top]:
        sites.append({"size_diff_kib": diff.size_diff / 1024, "count_diff": diff.count_diff,
                      "size_kib": diff.size / 1024, "kib_per_min": diff.size_diff / 1024 / minutes,
                      "traceback": [f"{f.filename}:{f.lineno}" for f in reversed(diff.traceback)]})
    total = {name: sum(stat.size for stat in snap.statistics("filename")) / 1024
             for name, snap in (("first", first), ("last", last))}
    return {"first": later[0].name, "last": later[-1].name, "minutes": minutes, "traced_kib": total, "sites": sites}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="measured time, after the first action")
    parser.add_argument("--source", choices=("sim", "replay"), default="sim")
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--task", default="metaworld/button-press-topdown-v3")
    parser.add_argument("--corruption", default="gaussian-noise:0.2")
    parser.add_argument("--model", type=Path, default=REPO / "models/metaworld.onnx")
    parser.add_argument("--policy.path", dest="policy_path", type=Path,
                        default=REPO / "sim-bridge/checkpoints/metaworld-pixel")
    parser.add_argument("--vla-latency-out", type=Path, help="crt-vla's --latency-out (it keeps per-hop samples "
                        "only with it, as it always did before 2026-12-16)")
    parser.add_argument("--sample-s", type=float, default=5.0)
    parser.add_argument("--warmup-min", type=float, help="ignored at the start (default: a fifth of --minutes)")
    parser.add_argument("--tolerance", type=float, default=0.05)
    parser.add_argument("--tracemalloc", type=float, metavar="PERIOD_S", help="trace the Python nodes, a snapshot "
                        "every PERIOD_S seconds")
    parser.add_argument("--trace-depth", type=int, default=12)
    parser.add_argument("--snapshots", type=Path, help="where the snapshots go (default: a new temporary folder)")
    parser.add_argument("--top", type=int, default=12, help="growing sites reported per traced node")
    parser.add_argument("--out", type=Path, help="the markdown report; the raw JSON goes beside it")
    args = parser.parse_args()
    warmup_min = args.warmup_min if args.warmup_min is not None else args.minutes / 5
    if args.tracemalloc and args.snapshots is None:
        args.snapshots = Path(tempfile.mkdtemp(prefix="crt-python-rss-"))
    logs = Path(tempfile.mkdtemp(prefix="crt-python-rss-logs-"))
    names = ["corrupt-node", "crt-node", "crt-vla"] + (["crt-sim"] if args.source == "sim" else [])
    # A script started in the background (``&``) ignores SIGINT, and so would every node it starts:
    # a Python node would then not stop on the SIGINT it is sent at the end. With a handler here,
    # the nodes start with the default one.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    port = free_port()
    session = open_session(port=port)  # first on the port: the rendezvous is this script's
    replay = Replay(session, args.task, args.size, args.rate_hz) if args.source == "replay" else None
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1"}
    processes: dict[str, subprocess.Popen] = {}
    for name in names:
        with (logs / f"{name}.log").open("w") as log:
            processes[name] = subprocess.Popen(node_argv(name, args, port), stdout=log, stderr=subprocess.STDOUT,
                                               env=env)
    pids = {name: p.pid for name, p in processes.items()} | {"this script": os.getpid()}
    series: dict[str, dict[str, list[int]]] = {name: {"VmRSS": [], "RssAnon": []} for name in pids}
    times_s: list[float] = []
    loads: list[tuple[float, float, float]] = []
    health: dict = {}
    try:
        if replay is not None:
            replay.start()
        deadline = time.monotonic() + 300
        while not (vla := _health(session, "crt-vla")) or not vla.messages.out:
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f"{name} exited: {(logs / f'{name}.log').read_text()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError("no action from crt-vla within 300 s")
            time.sleep(1)
        counts_start = {name: _counts(_health(session, name)) for name in HEALTHY}
        started = time.monotonic()
        load_start = os.getloadavg()
        cpu_start = {name: cpu_seconds(pid) for name, pid in pids.items()}
        print(f"first action; measuring {args.minutes:g} min (logs: {logs})", file=sys.stderr, flush=True)
        tracing = False
        while (elapsed := time.monotonic() - started) < 60 * args.minutes:
            if args.tracemalloc and not tracing and elapsed >= 60 * warmup_min:
                for name in PYTHON_NODES:
                    if name in processes:
                        processes[name].send_signal(signal.SIGUSR1)
                tracing = True
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f"{name} died during the run: {(logs / f'{name}.log').read_text()[-2000:]}")
            times_s.append(round(elapsed, 1))
            loads.append(os.getloadavg())
            for name, pid in pids.items():
                for field, value in status_fields(pid).items():
                    series[name][field].append(value)
            time.sleep(max(0.0, started + len(times_s) * args.sample_s - time.monotonic()))
        wall = time.monotonic() - started
        cpu = {name: (cpu_seconds(pid) - cpu_start[name]) / wall for name, pid in pids.items()}
        for name in HEALTHY:
            report = _health(session, name)
            end = _counts(report)
            health[name] = {"window": {key: end[key] - counts_start[name].get(key, 0) for key in end},
                            "latency_ms": {s.name: {"p50": s.p50_us / 1e3, "p99": s.p99_us / 1e3}
                                           for s in report.latency},
                            "settings": dict(report.settings)} if report else None
    finally:
        if replay is not None:
            replay.stop()
        for name in reversed(names):  # SIGINT: the Python nodes close their sessions and log a summary
            if processes[name].poll() is None:
                processes[name].send_signal(signal.SIGINT)
        for process in processes.values():
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=5)
        session.close()

    warmup = int(60 * warmup_min / args.sample_s)
    judged = {}
    for name, fields in series.items():
        rss = fields["VmRSS"]
        j = flatness(rss, warmup, args.tolerance)
        judged[name] = {"python": name in PYTHON_NODES, "start_mib": rss[0] / 1024,
                        "baseline_mib": j.baseline_kib / 1024, "end_mib": rss[-1] / 1024,
                        "min_mib": j.min_kib / 1024, "max_mib": j.max_kib / 1024,
                        "low": j.low, "high": j.high, "max_deviation": max(-j.low, j.high), "flat": j.flat,
                        "slope_mib_per_min": slope_mib_per_min(times_s[warmup:], rss[warmup:]),
                        "anon_slope_mib_per_min": slope_mib_per_min(times_s[warmup:], fields["RssAnon"][warmup:]),
                        "cpu_share": cpu[name]}
    traced = {name: growth(args.snapshots / name, args.top)
              for name in names if args.tracemalloc and name in PYTHON_NODES}
    ones = [load[0] for load in loads]
    result = {
        "command": " ".join(["nice -n 19 .venv/bin/python bench/python_rss.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d"), "source": args.source, "task": args.task, "rate_hz": args.rate_hz,
        "cameras": CAMERAS, "size": args.size, "corruption": args.corruption, "model": str(args.model.name),
        "policy": _repo_relative(args.policy_path),
        "profile": profile_of(rust_binary("crt-node", profile="release")), "minutes": wall / 60,
        "warmup_min": warmup_min, "sample_s": args.sample_s, "tolerance": args.tolerance,
        "tracemalloc_period_s": args.tracemalloc, "machine": f"{socket.gethostname()} {os.cpu_count()} CPUs",
        "nice": os.nice(0), "load_average": {"start": load_start, "end": os.getloadavg(), "min_1m": min(ones),
                                             "mean_1m": statistics.fmean(ones), "max_1m": max(ones)},
        "replay": {"published": replay.published, "late_ticks": replay.late_ticks} if replay else None,
        "health": health, "judged": judged, "tracemalloc": traced,
        "samples": {"t_s": times_s, "load_1m": ones, **{name: fields for name, fields in series.items()}},
    }
    report = render(result)
    print(report)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"node logs: {logs}" + (f"; snapshots: {args.snapshots}" if args.tracemalloc else ""), file=sys.stderr)
    return 0 if all(j["flat"] for j in judged.values() if j["python"]) else 1


def _counts(report) -> dict[str, int]:
    """A node's message counters (and crt-vla's failover counts), to take the window's differences."""
    if report is None:
        return {}
    messages = report.messages
    out = {"arrived": messages.arrived, "dropped": messages.dropped, "out": messages.out, "failed": messages.failed}
    for key in ("fallback_frames", "restored_frames", "episodes"):
        if key in report.settings:
            out[key] = int(report.settings[key])
    return out


def _health(session, node: str):
    try:
        return read_health(session, node, patience=5)
    except Exception:  # noqa: BLE001 - not up yet (ask raises when nobody answers in time)
        return None


def render(result: dict) -> str:
    load = result["load_average"]
    lines = [
        f"# Python nodes' RSS over {result['minutes']:.1f} min at {result['rate_hz']:g} Hz ({result['date']})",
        "",
        f"Command: `{result['command']}` (nice {result['nice']}). Source: "
        + ("the real sim bridge (`crt-sim --mode realtime`)" if result["source"] == "sim"
           else "frames replayed by the script")
        + f", `{result['task']}`, two {result['size']}² cameras ({', '.join(result['cameras'])}) -> corrupt-node "
        f"`{result['corruption']}` -> crt-node `{result['model']}` ({result['profile']}) -> crt-vla "
        f"(`{result['policy']}`). RSS every {result['sample_s']:g} s; warm-up {result['warmup_min']:g} min; "
        f"the bar: within ±{result['tolerance']:.0%} of the post-warm-up baseline. Machine: {result['machine']}; "
        f"load average (1 min) over the run {load['min_1m']:.2f}..{load['max_1m']:.2f}, mean {load['mean_1m']:.2f} "
        f"(start {', '.join(f'{x:.2f}' for x in load['start'])}; end {', '.join(f'{x:.2f}' for x in load['end'])})."
        + (f" tracemalloc on, a snapshot every {result['tracemalloc_period_s']:g} s: RSS includes the tracer's own."
           if result["tracemalloc_period_s"] else ""),
        "",
        "| process | start MiB | baseline MiB | end MiB | max deviation | slope MiB/min (RssAnon) | CPU | flat |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for name, j in result["judged"].items():
        label = f"**{name}**" if j["python"] else name
        lines.append(f"| {label} | {j['start_mib']:.1f} | {j['baseline_mib']:.1f} | {j['end_mib']:.1f} | "
                     f"{j['low']:+.2%} / {j['high']:+.2%} | {j['slope_mib_per_min']:+.4f} "
                     f"({j['anon_slope_mib_per_min']:+.4f}) | {j['cpu_share']:.0%} | {'yes' if j['flat'] else 'NO'} |")
    health = result["health"]
    if all(health.get(name) for name in HEALTHY):
        seconds = 60 * result["minutes"]
        raw, crt, vla = (health[name]["window"] for name in HEALTHY[::-1])
        restore = health["crt-node"]["latency_ms"].get("inference", {})
        lines += ["", f"In the measured window: {raw['arrived']} source frames reached corrupt-node "
                  f"({raw['arrived'] / seconds:.1f} Hz of the {result['rate_hz']:g} Hz asked); crt-node took "
                  f"{crt['arrived']} in and dropped {crt['dropped']} (latest-only; restore p50 "
                  f"{restore.get('p50', 0):.0f} ms, p99 {restore.get('p99', 0):.0f} ms); crt-vla answered "
                  f"{vla['out']} frames ({vla['out'] / seconds:.1f} Hz, {vla['failed']} failed, {vla.get('episodes')} "
                  f"episodes begun), {vla.get('fallback_frames')} of them from a corrupted frame (its restored one "
                  "later than the failover's deadline)."]
    for name, traced in result["tracemalloc"].items():
        lines += ["", f"## tracemalloc: {name}", ""]
        if "error" in traced:
            lines.append(traced["error"])
            continue
        lines += [f"Snapshots {traced['first']} against {traced['last']} (s after tracing began at the warm-up's end; "
                  f"{traced['minutes']:.1f} min apart): traced "
                  f"{traced['traced_kib']['first']:.0f} -> {traced['traced_kib']['last']:.0f} KiB.", "",
                  "| growth KiB | KiB/min | blocks | site (innermost first) |", "|---:|---:|---:|---|"]
        for site in traced["sites"]:
            where = " < ".join(_short(frame) for frame in site["traceback"][:4])
            lines.append(f"| {site['size_diff_kib']:+.1f} | {site['kib_per_min']:+.2f} | {site['count_diff']:+d} | "
                         f"{where} |")
    return "\n".join(lines) + "\n"


def _repo_relative(path: Path) -> str:
    return str(path.relative_to(REPO) if path.is_relative_to(REPO) else path)


def _short(frame: str) -> str:
    for marker in ("site-packages/", "sim-bridge/src/", "/lib/python3"):
        if marker in frame:
            return frame.split(marker, 1)[1]
    return frame


if __name__ == "__main__":
    sys.exit(main())
