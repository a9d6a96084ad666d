"""Measured recovery: crt-node killed mid-episode at 30 Hz, restarted, and what crt-vla made of it.

    nice -n 19 .venv/bin/python bench/recovery.py --kills 24 \
        --out bench/results/recovery-$(date +%F).md          # and recovery-DATE.json beside it

The graph is the real one except the simulator: this script publishes real 128² Meta-World frames
(one scripted-expert episode, rendered once before the run and replayed) on ``robot/cam/raw`` at
``--rate-hz``, as the sim bridge's real-time mode would, without a simulator competing for the
CPU. ``corrupt-node`` corrupts them, ``crt-node`` restores them with ``--model``, ``crt-vla`` (the
pixel policy, ``--on-restorer-loss fallback``, frame period measured from the frames) acts, and the
actions come back here. This script holds the loopback rendezvous, so the node it kills is only
crt-node.

Per kill, in its own episode: once restored actions flow, SIGKILL crt-node, start it again
``--down-s`` later, and go on until restored actions are back (then one more second). Measured:

- detection: kill -> crt-vla's ``restorer-lost`` event, and kill -> the first action computed from a
  corrupted frame (crt-vla's send stamp); also the wait the event reports (the missing step's
  corrupted frame -> the event), which the failover bounds at two frame periods;
- recovery: restart -> the first action computed from a restored frame (and -> the
  ``restorer-back`` event);
- the outage's steps (after the last restored action before the kill, before the first restored
  one after the restart): served unrestored (an action from a corrupted frame) or lost (no action);
- outside the outages: steps without an action and losses crt-vla reported although crt-node ran
  (false losses), the baseline of a loaded machine.

Times are the bus's Unix ns (one machine, one clock): the kill and restart stamps taken here, the
event stamps crt-vla writes in its ``--record``, the hop stamps the actions carry.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

from crt_bridge.binaries import rust_binary
from crt_bridge.bus import HopPublisher, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import build_frame
from crt_bridge.bus.health import read_health
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_action
from crt_bridge.eval.graph import terminate

REPO = Path(__file__).resolve().parents[1]
# Steps per episode at most (30 s at 30 Hz): what this script keeps per episode is bounded by it.
MAX_STEPS = 900
# Before the measured episodes, one that only waits for the graph (crt-vla loads its policy meanwhile).
WARM_UP_EPISODE = 1_000_000


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(condition, what: str, patience: float):
    """``condition()``'s first truthy value; a RuntimeError naming ``what`` after ``patience`` s."""
    deadline = time.monotonic() + patience
    while not (result := condition()):
        if time.monotonic() >= deadline:
            raise RuntimeError(f"no {what} within {patience:.0f} s")
        time.sleep(0.01)
    return result


def render_episode(task: str, size: int, steps: int, seed: int) -> list[tuple[dict, list[float]]]:
    """One scripted-expert episode's frames (images, state), rendered once."""
    from crt_bridge.sim import make_simulator
    from crt_bridge.sim.expert import MetaWorldExpert

    sim = make_simulator(task, seed=seed, width=size, height=size)
    expert = MetaWorldExpert()
    try:
        obs, frames = sim.reset(0), []
        for _ in range(steps):
            frames.append(({camera: pixels.copy() for camera, pixels in obs.images.items()}, list(obs.state)))
            obs = sim.step(expert.action(sim.task, obs.state))
        return frames
    finally:
        sim.close()


class Camera(threading.Thread):
    """Publishes the rendered frames at a fixed rate as the simulator bridge would: the current
    episode's next step on every tick, whether or not actions come. A tick missed by more than a
    period (the machine was busy) is not made up: the next frame goes out now."""

    def __init__(self, session, task: str, frames: list, rate_hz: float):
        super().__init__(daemon=True)
        self.publisher = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        self.task, self.frames, self.period = task, frames, 1.0 / rate_hz
        self.episode: int | None = None
        self.step = 0
        self.published: dict[tuple[int, int], int] = {}
        self.late_ticks = 0
        self._lock = threading.Lock()
        self._halt = threading.Event()

    def start_episode(self, episode: int) -> None:
        with self._lock:
            self.episode, self.step = episode, 0

    def steps(self, episode: int) -> int:
        with self._lock:
            return self.step if self.episode == episode else 0

    def run(self) -> None:
        next_tick = time.monotonic()
        while not self._halt.is_set():
            with self._lock:
                episode, step = self.episode, self.step
                if episode is not None and step < MAX_STEPS:
                    self.step += 1
            if episode is not None and step < MAX_STEPS:
                images, state = self.frames[step % len(self.frames)]
                frame = build_frame(task=self.task, instruction="", episode=episode, step=step, seed=0,
                                    images=images, state=state)
                sent = now_unix_ns()
                self.publisher.publish(frame, sent)
                self.published[(episode, step)] = sent
            next_tick += self.period
            if time.monotonic() > next_tick + self.period:
                self.late_ticks += 1
                next_tick = time.monotonic()
            self._halt.wait(max(0.0, next_tick - time.monotonic()))

    def stop(self) -> None:
        self._halt.set()


@dataclass(frozen=True)
class Answer:
    restored: bool
    sent_unix_ns: int  # crt-vla's send stamp


class Actions:
    """Every action that comes back: the first one per (episode, step), bounded by MAX_STEPS."""

    def __init__(self, session):
        self.by_step: dict[int, dict[int, Answer]] = {}
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(keys.ACTION, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            action = decode_action(sample.payload.to_bytes(), DEFAULT_LIMITS)
        except Rejection:
            return
        if not action.hops or action.step >= MAX_STEPS:
            return
        answer = Answer("crt-node" in [hop.node for hop in action.hops], action.hops[-1].send_unix_ns)
        with self._lock:
            self.by_step.setdefault(action.episode, {}).setdefault(action.step, answer)

    def of(self, episode: int) -> dict[int, Answer]:
        with self._lock:
            return dict(self.by_step.get(episode, {}))


class Nodes:
    """The processes of the graph, each logging to its own file."""

    def __init__(self, args, port: int, logs: Path):
        self.args, self.port, self.logs = args, port, logs
        self.processes: list[subprocess.Popen] = []
        self.crt_node: subprocess.Popen | None = None
        self.crt_node_starts = 0

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = (self.logs / f"{name}.log").open("a")
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1"}
        process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)
        self.processes.append(process)
        return process

    def start(self, record: Path) -> None:
        bus = ["--zenoh-port", str(self.port)]
        self._spawn("corrupt-node", [str(rust_binary("corrupt-node", self.args.bin_dir)), "--corruption",
                                     self.args.corruption, "--seed", "0", *bus])
        self.start_crt_node()
        self._spawn("crt-vla", [sys.executable, "-m", "crt_bridge.vla.node", "--policy.path",
                                str(self.args.policy_path), "--on-restorer-loss", "fallback", "--loss-deadline-periods",
                                str(self.args.deadline_periods), "--record", str(record), *bus])

    def start_crt_node(self) -> None:
        self.crt_node_starts += 1
        self.crt_node = self._spawn("crt-node", [str(rust_binary("crt-node", self.args.bin_dir)), "--model",
                                                 str(self.args.model), "--threads", str(self.args.crt_threads),
                                                 "--zenoh-port", str(self.port)])

    def kill_crt_node(self) -> int:
        """SIGKILL: no goodbye on the bus, as in a crash. Returns the kill's stamp."""
        stamp = now_unix_ns()
        self.crt_node.send_signal(signal.SIGKILL)
        self.crt_node.wait(timeout=10)
        return stamp

    def stop(self) -> None:
        for process in reversed(self.processes):
            terminate(process)


@dataclass
class Kill:
    episode: int
    kill_unix_ns: int
    restart_unix_ns: int
    last_step: int
    detection_ms: float | None = None
    first_fallback_ms: float | None = None
    loss_wait_ms: float | None = None
    restored_after_restart_ms: float | None = None
    # restart -> crt-node's "crt-node ready" log line (ONNX Runtime and the model loaded, on the bus)
    ready_after_restart_ms: float | None = None
    back_event_after_restart_ms: float | None = None
    outage_steps: int = 0
    unrestored: int = 0
    lost: int = 0
    longest_gap: int = 0
    healthy_steps: int = 0
    healthy_missing: int = 0
    healthy_unrestored: int = 0
    # restorer-lost events between the kill and the first restored action after the restart (1 when
    # the loss is seen once), and outside that span while crt-node ran.
    outage_losses: int = 0
    false_losses: int = 0


def run_kill(episode: int, camera: Camera, actions: Actions, nodes: Nodes, args) -> tuple[int, int, int]:
    """One episode with one kill; returns (kill stamp, restart stamp, last step published)."""
    camera.start_episode(episode)
    warm = int(args.warm_s * args.rate_hz)
    # Healthy first: enough steps, and the newest ten answered from restored frames.
    wait_for(lambda: camera.steps(episode) >= warm and _restored_run(actions.of(episode), 10),
             f"restored actions in episode {episode}", 120)
    killed = nodes.kill_crt_node()
    restart_at = killed + int(args.down_s * 1e9)
    wait_for(lambda: now_unix_ns() >= restart_at, "restart time", args.down_s + 5)
    restarted = now_unix_ns()
    nodes.start_crt_node()
    wait_for(lambda: any(a.restored and a.sent_unix_ns > restarted for a in actions.of(episode).values()),
             f"a restored action after restart {nodes.crt_node_starts}", 60)
    tail_until = time.monotonic() + args.tail_s
    wait_for(lambda: time.monotonic() >= tail_until, "the episode's tail", args.tail_s + 5)
    return killed, restarted, camera.steps(episode) - 1


def warm_up(camera: Camera, actions: Actions, patience: float = 300.0) -> None:
    """Until thirty steps in a row come back restored: every node up and every route made (a warm-up
    episode that reaches MAX_STEPS first is followed by another)."""
    deadline = time.monotonic() + patience
    for episode in itertools.count(WARM_UP_EPISODE):
        camera.start_episode(episode)
        def state(episode=episode):
            if _restored_run(actions.of(episode), 30):
                return "restoring"
            return "full" if camera.steps(episode) >= MAX_STEPS else None

        done = wait_for(state, "a graph restoring frames", max(1.0, deadline - time.monotonic()))
        if done == "restoring":
            return


def _restored_run(answers: dict[int, Answer], length: int) -> bool:
    newest = sorted(answers)[-length:]
    return len(newest) == length and all(answers[s].restored for s in newest)


def analyse(kill: Kill, answers: dict[int, Answer], events: list[dict]) -> Kill:
    """The per-kill numbers from the actions of its episode and crt-vla's events."""
    ms = 1e6
    before = [s for s, a in answers.items() if a.restored and a.sent_unix_ns < kill.kill_unix_ns]
    after = [s for s, a in answers.items() if a.restored and a.sent_unix_ns > kill.restart_unix_ns]
    last_ok, back = max(before), min(after)
    outage = range(last_ok + 1, back)
    kill.outage_steps = len(outage)
    kill.unrestored = sum(1 for s in outage if s in answers and not answers[s].restored)
    kill.lost = sum(1 for s in outage if s not in answers)
    gap = 0
    for s in outage:
        gap = gap + 1 if s not in answers else 0
        kill.longest_gap = max(kill.longest_gap, gap)
    healthy = [s for s in range(kill.last_step + 1) if s <= last_ok or s >= back]
    kill.healthy_steps = len(healthy)
    kill.healthy_missing = sum(1 for s in healthy if s not in answers)
    kill.healthy_unrestored = sum(1 for s in healthy if s in answers and not answers[s].restored)
    fallbacks = [a.sent_unix_ns for a in answers.values() if not a.restored and a.sent_unix_ns > kill.kill_unix_ns]
    if fallbacks:
        kill.first_fallback_ms = (min(fallbacks) - kill.kill_unix_ns) / ms
    losses = [e for e in events if e["event"] == "restorer-lost"]
    ours = [e for e in losses if kill.kill_unix_ns < e["unix_ns"] < answers[back].sent_unix_ns]
    if ours:
        kill.detection_ms = (ours[0]["unix_ns"] - kill.kill_unix_ns) / ms
        kill.loss_wait_ms = ours[0]["waited_ms"]
    kill.outage_losses = len(ours)
    kill.false_losses = len(losses) - len(ours)
    backs = [e for e in events if e["event"] == "restorer-back" and e["unix_ns"] > kill.restart_unix_ns]
    if backs:
        kill.back_event_after_restart_ms = (backs[0]["unix_ns"] - kill.restart_unix_ns) / ms
    kill.restored_after_restart_ms = (answers[back].sent_unix_ns - kill.restart_unix_ns) / ms
    return kill


def ready_stamps(log: Path) -> list[int]:
    """The Unix ns of every "crt-node ready" line in crt-node's log (tracing's UTC timestamps)."""
    stamps = []
    for line in log.read_text(errors="replace").splitlines():
        line = re.sub(r"\x1b\[[0-9;]*m", "", line)
        if "crt-node ready" in line:
            when = datetime.fromisoformat(line.split()[0].replace("Z", "+00:00"))
            stamps.append(int(when.timestamp() * 1e9))
    return stamps


def summary(kills: list[Kill], period_ms: float) -> dict:
    def stats(name: str) -> dict:
        values = [getattr(k, name) for k in kills if getattr(k, name) is not None]
        if not values:
            return {"n": 0}
        return {"n": len(values), "median": statistics.median(values), "max": max(values), "min": min(values)}

    fields = ["detection_ms", "first_fallback_ms", "loss_wait_ms", "ready_after_restart_ms",
              "restored_after_restart_ms", "back_event_after_restart_ms", "outage_steps", "unrestored", "lost",
              "longest_gap"]
    out = {name: stats(name) for name in fields}
    for name in ("detection_ms", "first_fallback_ms", "loss_wait_ms"):
        if out[name]["n"]:
            out[name]["median_periods"] = out[name]["median"] / period_ms
            out[name]["max_periods"] = out[name]["max"] / period_ms
    out["detected"] = sum(1 for k in kills if k.detection_ms is not None)
    out["false_losses"] = sum(k.false_losses for k in kills)
    out["outage_losses"] = [k.outage_losses for k in kills]
    out["healthy_steps"] = sum(k.healthy_steps for k in kills)
    out["healthy_missing"] = sum(k.healthy_missing for k in kills)
    out["healthy_unrestored"] = sum(k.healthy_unrestored for k in kills)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=24)
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--down-s", type=float, default=1.0, help="crt-node stays dead this long")
    parser.add_argument("--warm-s", type=float, default=2.0, help="healthy steps before each kill, in seconds")
    parser.add_argument("--tail-s", type=float, default=1.0, help="steps after the return, in seconds")
    parser.add_argument("--task", default="metaworld/button-press-topdown-v3")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--corruption", default="gaussian-noise:0.2")
    parser.add_argument("--model", type=Path, default=REPO / "models/metaworld.onnx")
    parser.add_argument("--crt-threads", type=int, default=1)
    parser.add_argument("--deadline-periods", type=float, default=2.0, help="crt-vla's --loss-deadline-periods")
    parser.add_argument("--policy.path", dest="policy_path", type=Path,
                        default=REPO / "sim-bridge/checkpoints/metaworld-pixel")
    parser.add_argument("--bin-dir", help="where the Rust nodes are (default: as crt_bridge.binaries finds them)")
    parser.add_argument("--out", type=Path, help="the markdown report; the raw JSON goes beside it")
    args = parser.parse_args()
    if args.kills < 1 or not 1 <= args.rate_hz <= 240:
        parser.error("--kills must be >= 1 and --rate-hz in [1, 240]")

    print(f"rendering {args.size}² frames of {args.task} ...", file=sys.stderr, flush=True)
    frames = render_episode(args.task, args.size, 150, seed=0)
    logs = Path(tempfile.mkdtemp(prefix="crt-recovery-"))
    record = logs / "crt-vla.jsonl"
    port = free_port()
    session = open_session(port=port)  # first on the port: the rendezvous is this script's
    nodes = Nodes(args, port, logs)
    camera = Camera(session, args.task, frames, args.rate_hz)
    actions = Actions(session)
    kills: list[Kill] = []
    health: dict = {}
    started = time.monotonic()
    try:
        nodes.start(record)
        camera.start()
        warm_up(camera, actions)
        for index in range(args.kills):
            kills.append(Kill(index, *run_kill(index, camera, actions, nodes, args)))
            print(f"kill {index + 1}/{args.kills} done", file=sys.stderr, flush=True)
        camera.stop()
        for node in ("crt-vla", "crt-node", "corrupt-node"):
            health[node] = _health(session, node)
    finally:
        camera.stop()
        nodes.stop()
        session.close()
    wall = time.monotonic() - started
    events = [json.loads(line) for line in record.read_text().splitlines()]
    events = [e for e in events if "event" in e]
    ready = ready_stamps(logs / "crt-node.log")
    for kill in kills:
        analyse(kill, actions.of(kill.episode), [e for e in events if e["episode"] == kill.episode])
        after = [stamp for stamp in ready if stamp > kill.restart_unix_ns]
        if after:
            kill.ready_after_restart_ms = (after[0] - kill.restart_unix_ns) / 1e6
    period_ms = 1e3 / args.rate_hz
    published = len(camera.published)
    stamps = sorted(camera.published.values())
    result = {
        "command": " ".join(["bench/recovery.py", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d"), "rate_hz": args.rate_hz, "period_ms": period_ms,
        "achieved_hz": (published - 1) / ((stamps[-1] - stamps[0]) / 1e9),
        "late_ticks": camera.late_ticks, "published": published, "wall_s": round(wall, 1),
        "task": args.task, "size": args.size, "corruption": args.corruption, "model": str(args.model),
        "policy": str(args.policy_path), "down_s": args.down_s, "deadline_periods": args.deadline_periods,
        "binaries": str(rust_binary("crt-node", args.bin_dir).parent), "load_average": os.getloadavg(),
        "summary": summary(kills, period_ms), "kills": [asdict(k) for k in kills], "health": health,
    }
    report = render(result)
    print(report)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"node logs and crt-vla's record: {logs}", file=sys.stderr)
    return 0


def _health(session, node: str) -> dict:
    report = read_health(session, node, patience=10)
    return {"settings": dict(report.settings),
            "messages": {"arrived": report.messages.arrived, "accepted": report.messages.accepted,
                         "dropped": report.messages.dropped, "out": report.messages.out},
            "latency": {span.name: {"p50_ms": span.p50_us / 1e3, "p99_ms": span.p99_us / 1e3}
                        for span in report.latency}}


def render(result: dict) -> str:
    s, period = result["summary"], result["period_ms"]

    def row(label: str, name: str, unit: str = "ms") -> str:
        cell = s[name]
        if not cell["n"]:
            return f"| {label} | -- | -- | 0 |"
        if unit == "ms":
            return (f"| {label} | {cell['median']:.0f} ms ({cell['median'] / period:.2f} periods) | "
                    f"{cell['max']:.0f} ms ({cell['max'] / period:.2f}) | {cell['n']} |")
        return f"| {label} | {cell['median']:g} | {cell['max']:g} | {cell['n']} |"

    kills = len(result["kills"])
    lines = [
        f"# Recovery from a killed crt-node at {result['rate_hz']:g} Hz ({result['date']})",
        "",
        f"Command: `nice -n 19 .venv/bin/python {result['command']}`. {kills} kills, one per episode; "
        f"crt-node down {result['down_s']:g} s each time, then restarted. Frames: {result['size']}² "
        f"`{result['task']}` (rendered once, replayed) -> corrupt-node `{result['corruption']}` -> crt-node "
        f"`{result['model']}` -> crt-vla (`{result['policy']}`, `--on-restorer-loss fallback`, deadline "
        f"{result['deadline_periods']:g} frame periods, the period measured) -> here. Binaries: "
        f"`{result['binaries']}`. Published {result['published']} frames "
        f"({result['achieved_hz']:.1f} Hz achieved, {result['late_ticks']} ticks over a period late); "
        f"load average at the end {', '.join(f'{x:.1f}' for x in result['load_average'])}.",
        "",
        "| per kill | median | max | n |",
        "|---|---:|---:|---:|",
        row("detection: kill -> restorer-lost", "detection_ms"),
        row("kill -> first action from a corrupted frame", "first_fallback_ms"),
        row("missing step's corrupted frame -> restorer-lost", "loss_wait_ms"),
        row("restart -> crt-node ready (its log: ONNX Runtime and model loaded)", "ready_after_restart_ms"),
        row("restart -> first action from a restored frame", "restored_after_restart_ms"),
        row("restart -> restorer-back", "back_event_after_restart_ms"),
        row("outage steps (no restored action)", "outage_steps", "steps"),
        row("of which served unrestored", "unrestored", "steps"),
        row("of which lost (no action)", "lost", "steps"),
        row("longest run of steps without an action", "longest_gap", "steps"),
        "",
        f"Detected {s['detected']} of {kills} kills; restorer-lost events per outage: "
        f"{', '.join(map(str, s['outage_losses']))}. Outside the outages: of {s['healthy_steps']} steps, "
        f"{s['healthy_missing']} got no action and {s['healthy_unrestored']} an action from a corrupted frame; "
        f"crt-vla reported {s['false_losses']} losses while crt-node ran (false losses: a restored frame "
        "later than the deadline, or none for that step).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
