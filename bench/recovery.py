"""Measured recovery: a node of the graph (crt-node, corrupt-node, or the Zenoh router of the router
deployment) killed mid-episode at 30 Hz, restarted, and what the rest of the graph made of it.

    nice -n 19 .venv/bin/python bench/recovery.py --victim crt-node --kills 24 \
        --out bench/results/recovery-$(date +%F).md          # and recovery-DATE.json beside it
    nice -n 19 .venv/bin/python bench/recovery.py --victim corrupt-node --kills 24 \
        --out bench/results/recovery-corrupt-node-$(date +%F).md
    nice -n 19 .venv/bin/python bench/recovery.py --victim router --kills 24 \
        --out bench/results/recovery-router-$(date +%F).md

The graph is the real one except the simulator: this script publishes real 128² Meta-World frames
(one scripted-expert episode, rendered once before the run and replayed) on ``robot/cam/raw`` at
``--rate-hz``, as the sim bridge's real-time mode would, without a simulator competing for the
CPU. ``corrupt-node`` corrupts them, ``crt-node`` restores them with ``--model``, ``crt-vla`` (the
pixel policy, ``--on-restorer-loss fallback``, frame period measured from the frames) acts, and the
actions come back here; so do the corrupted and the restored frames, so what reached each stage is
known step by step. The Rust nodes are the ``--profile`` build (release by default).

The bus (``Bus``): for ``--victim crt-node`` and ``corrupt-node``, the embedded loopback default on
an isolated port, whose rendezvous this script holds (so the node it kills is never the one holding
it). For ``--victim router``, the router deployment: a Zenoh 1.10 router from the Python wheel (no
``zenohd`` is shipped; as in ``deploy/README.md``) with ``deploy/zenoh/router.json5`` on a free
port, and every process, this one included, its client with ``deploy/zenoh/client-of-router.json5``
(``--connect`` pointing at that port): the shipped files, only the endpoint moved (``--client-config``
takes another client file, e.g. to try other connect/retry settings).

Per kill, in its own episode: once restored actions flow, SIGKILL the victim, start it again
``--down-s`` later, and go on until restored actions are back (then ``--tail-s`` more). Only the
victim is ever restarted: the other nodes must find their way back by themselves (each node's
start count and pid, against the pid its health reports at the end, say whether they did).
Measured, per kill:

- crt-vla's failover (crt-node killed): kill -> its ``restorer-lost`` event, and kill -> the first
  action computed from a corrupted frame (crt-vla's send stamp); the wait the event reports (the
  missing step's corrupted frame -> the event), which the failover bounds at two frame periods;
  restart -> ``restorer-back``;
- the silence (corrupt-node or router killed: no frame reaches crt-vla, so it cannot fall back):
  kill -> the last action sent before the restart;
- the return: restart -> the victim's "ready" log line; restart -> the first frame of each hop
  after it (that hop's send stamp: the first raw frame that reached corrupt-node, the first
  corrupted, the first restored frame), the first action, the first action from a restored frame;
- the outage's steps (after the last restored action before the kill, before the first restored
  one after the restart): served unrestored (an action from a corrupted frame) or lost (no action);
  and per stage, the steps that never reached it (between the last step that reached it before the
  kill and the first that reached it after the restart: corrupt-node's output, crt-node's, an
  action), and the steps published while the victim was down;
- outside the outages: steps without an action and losses crt-vla reported while every node ran
  (false losses), the baseline of a loaded machine.

A step reached a stage when this script received it there or at a later stage (a restored frame
of step s proves corrupt-node's frame of step s reached crt-node). Times are the bus's Unix ns (one
machine, one clock): the kill and restart stamps taken here, the event stamps crt-vla writes in its
``--record``, the hop stamps the frames and actions carry, the victim's log lines.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

from crt_node import free_port  # bench/ is on sys.path when run as a script

from crt_bridge.binaries import profile_of, rust_binary
from crt_bridge.bus import HopPublisher, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import build_frame
from crt_bridge.bus.health import read_health
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_action, decode_frame
from crt_bridge.eval.graph import terminate

REPO = Path(__file__).resolve().parents[1]
ROUTER_CONFIG = REPO / "deploy/zenoh/router.json5"
CLIENT_CONFIG = REPO / "deploy/zenoh/client-of-router.json5"
VICTIMS = ("crt-node", "corrupt-node", "router")
# The graph's nodes in start order (the router only in the router deployment).
NODES = ("router", "corrupt-node", "crt-node", "crt-vla")
# Steps per episode at most (30 s at 30 Hz): what this script keeps per episode is bounded by it.
MAX_STEPS = 900
# Before the measured episodes, one that only waits for the graph (crt-vla loads its policy meanwhile).
WARM_UP_EPISODE = 1_000_000
# The router process: a Zenoh router from the Python wheel on router.json5 with its listener moved
# (argv: the config, the endpoint), which logs a "router ready" line in the nodes' format once
# zenoh.open has returned (its listener is bound by then, and may already have taken clients).
ROUTER_PROGRAM = """
import sys, time
from datetime import datetime, timezone
import zenoh
from crt_bridge.bus.session import session_config
session = zenoh.open(session_config(sys.argv[1], listen=[sys.argv[2]]))
print(datetime.now(timezone.utc).isoformat(), "router ready", flush=True)
while True:
    time.sleep(3600)
"""


def wait_for(condition, what: str, patience: float):
    """``condition()``'s first truthy value; a RuntimeError naming ``what`` after ``patience`` s."""
    deadline = time.monotonic() + patience
    while not (result := condition()):
        if time.monotonic() >= deadline:
            raise RuntimeError(f"no {what} within {patience:.0f} s")
        time.sleep(0.01)
    return result


@dataclass(frozen=True)
class Bus:
    """How every process joins the bus: the loopback default on ``port`` (this script, first on it,
    holds the rendezvous), or as a client of the router listening on ``host``:``port``."""

    router: bool
    port: int
    client_config: Path = CLIENT_CONFIG
    host: str = "127.0.0.1"

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.host}:{self.port}"

    def node_args(self) -> list[str]:
        """The bus options of a node (Rust and Python take the same)."""
        if self.router:
            return ["--zenoh-config", str(self.client_config), "--connect", self.endpoint]
        return ["--zenoh-port", str(self.port)]

    def open(self):
        """This script's session."""
        if self.router:
            return open_session(zenoh_config=str(self.client_config), connect=[self.endpoint])
        return open_session(port=self.port)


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
    episode's next step on every tick, whether or not actions come (and whether or not the bus is
    there: a frame published while the router is down is lost). A tick missed by more than a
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

    def pause(self) -> None:
        """Publishes nothing until the next ``start_episode``."""
        with self._lock:
            self.episode = None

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
class Seen:
    """The first message of a step at a stage."""

    restored: bool  # crt-node's hop is in it
    sent_unix_ns: int  # its last hop's send stamp (for an action, crt-vla's)
    hops: tuple[tuple[str, int], ...]  # (node, send stamp) of every hop, from sim-bridge on


class Stage:
    """Every message that comes back on ``key`` (frames or actions): the first one per
    (episode, step), bounded by MAX_STEPS."""

    def __init__(self, session, key: str, decode):
        self.decode = decode
        self.by_step: dict[int, dict[int, Seen]] = {}
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            message = self.decode(sample.payload.to_bytes(), DEFAULT_LIMITS)
        except Rejection:
            return
        if not message.hops or message.step >= MAX_STEPS:
            return
        hops = tuple((hop.node, hop.send_unix_ns) for hop in message.hops)
        seen = Seen(any(node == "crt-node" for node, _ in hops), hops[-1][1], hops)
        with self._lock:
            self.by_step.setdefault(message.episode, {}).setdefault(message.step, seen)

    def of(self, episode: int) -> dict[int, Seen]:
        with self._lock:
            return dict(self.by_step.get(episode, {}))


@dataclass
class Stages:
    """What comes back from each stage of the graph: corrupt-node's frames, crt-node's, crt-vla's actions."""

    corrupted: Stage
    restored: Stage
    actions: Stage

    @classmethod
    def watch(cls, session) -> Stages:
        return cls(Stage(session, keys.CAM_CORRUPTED, decode_frame), Stage(session, keys.CAM_RESTORED, decode_frame),
                   Stage(session, keys.ACTION, decode_action))

    def sends(self, episode: int) -> dict[str, dict[int, int]]:
        """Per node, the send stamp of each step it sent on that reached any stage here: a later
        stage's message carries the hops of every earlier one."""
        out: dict[str, dict[int, int]] = {}
        for stage in (self.corrupted, self.restored, self.actions):
            for step, seen in stage.of(episode).items():
                for node, sent in seen.hops:
                    out.setdefault(node, {}).setdefault(step, sent)
        return out


class Nodes:
    """The processes of the graph, each logging to its own file. Only the victim is ever restarted."""

    def __init__(self, args, bus: Bus, logs: Path, record: Path):
        self.args, self.bus, self.logs, self.record = args, bus, logs, record
        self.processes: dict[str, subprocess.Popen] = {}  # the running instance of each node
        self.starts: Counter[str] = Counter()
        self._every: list[subprocess.Popen] = []

    @property
    def names(self) -> list[str]:
        return [name for name in NODES if name != "router" or self.bus.router]

    def binary(self, name: str) -> Path:
        return rust_binary(name, self.args.bin_dir, self.args.profile)

    def _argv(self, name: str) -> list[str]:
        args, bus = self.args, self.bus.node_args()
        if name == "router":
            return [sys.executable, "-c", ROUTER_PROGRAM, str(ROUTER_CONFIG), self.bus.endpoint]
        if name == "corrupt-node":
            return [str(self.binary(name)), "--corruption", args.corruption, "--seed", "0", *bus]
        if name == "crt-node":
            return [str(self.binary(name)), "--model", str(args.model), "--threads", str(args.crt_threads), *bus]
        return [sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(args.policy_path),
                "--on-restorer-loss", "fallback", "--loss-deadline-periods", str(args.deadline_periods),
                "--record", str(self.record), *bus]

    def start(self, name: str) -> None:
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": "1"}
        with (self.logs / f"{name}.log").open("a") as log:
            process = subprocess.Popen(self._argv(name), stdout=log, stderr=subprocess.STDOUT, env=env)
        self.processes[name] = process
        self.starts[name] += 1
        self._every.append(process)

    def start_all(self) -> None:
        """Every node; the router first, listening before any client opens."""
        for name in self.names:
            self.start(name)
            if name == "router":
                wait_for(lambda: self.ready("router"), "router ready line in its log", 60)

    def ready(self, name: str) -> list[int]:
        return ready_stamps(self.logs / f"{name}.log", name)

    def kill(self, name: str) -> int:
        """SIGKILL: no goodbye on the bus, as in a crash. Returns the kill's stamp."""
        stamp = now_unix_ns()
        self.processes[name].send_signal(signal.SIGKILL)
        self.processes[name].wait(timeout=10)
        return stamp

    def report(self, health: dict) -> dict:
        """Per node: how often it was started, whether it still runs, and whether the pid its health
        reports (read over the bus at the end) is the one started last."""
        out = {}
        for name in self.names:
            process = self.processes[name]
            reported = health.get(name, {}).get("pid")
            out[name] = {"starts": self.starts[name], "pid": process.pid, "running": process.poll() is None,
                         "health_pid": reported, "same_pid": reported == process.pid if reported else None}
        return out

    def stop(self) -> None:
        for name in reversed(self.names):  # crt-vla first, the router last
            terminate(self.processes[name])
        for process in self._every:
            terminate(process)


@dataclass
class Kill:
    episode: int
    kill_unix_ns: int
    restart_unix_ns: int
    last_step: int
    # crt-vla's failover (the crt-node victim): kill -> restorer-lost, kill -> first action from a
    # corrupted frame, the missing step's corrupted frame -> restorer-lost, restart -> restorer-back
    detection_ms: float | None = None
    first_fallback_ms: float | None = None
    loss_wait_ms: float | None = None
    back_event_after_restart_ms: float | None = None
    # restart -> the victim's "ready" log line (crt-node: ONNX Runtime and the model loaded, on the
    # bus; corrupt-node: on the bus; the router: its zenoh.open returned)
    ready_after_restart_ms: float | None = None
    # kill -> the last action sent before the restart (negative: sent before the kill)
    last_action_ms: float | None = None
    # restart -> each hop's first send after it: sim-bridge's (of a raw frame that reached
    # corrupt-node), corrupt-node's, crt-node's, crt-vla's (any action; an action from a restored frame)
    raw_back_ms: float | None = None
    corrupted_back_ms: float | None = None
    restored_back_ms: float | None = None
    action_back_ms: float | None = None
    restored_after_restart_ms: float | None = None
    # the outage: steps after the last restored action before the kill, before the first after the restart
    outage_steps: int = 0
    unrestored: int = 0
    unrestored_after_restart: int = 0  # of those, sent after the restart
    lost: int = 0
    # restored all the same: the victim's frames in flight at the kill, acted on after it
    in_flight: int = 0
    longest_gap: int = 0
    # steps published between the kill and the restart
    down_published: int = 0
    # per stage, the steps that never reached it, between the last that did before the kill and
    # the first that did after the restart: corrupt-node's output, crt-node's, an action
    corrupted_missing: int = 0
    restored_missing: int = 0
    action_missing: int = 0
    healthy_steps: int = 0
    healthy_missing: int = 0
    healthy_unrestored: int = 0
    # restorer-lost events between the kill and the first restored action after the restart (1 when
    # the loss is seen once), and outside that span while every node ran.
    outage_losses: int = 0
    false_losses: int = 0


def run_kill(episode: int, camera: Camera, actions: Stage, nodes: Nodes, args) -> tuple[int, int, int]:
    """One episode with one kill of ``args.victim``; returns (kill stamp, restart stamp, last step published)."""
    camera.start_episode(episode)
    warm = int(args.warm_s * args.rate_hz)
    # Healthy first: enough steps, and the newest ten answered from restored frames.
    wait_for(lambda: camera.steps(episode) >= warm and _restored_run(actions.of(episode), 10),
             f"restored actions in episode {episode}", 120)
    killed = nodes.kill(args.victim)
    restart_at = killed + int(args.down_s * 1e9)
    wait_for(lambda: now_unix_ns() >= restart_at, "restart time", args.down_s + 5)
    restarted = now_unix_ns()
    nodes.start(args.victim)
    wait_for(lambda: any(a.restored and a.sent_unix_ns > restarted for a in actions.of(episode).values()),
             f"a restored action after restart {nodes.starts[args.victim] - 1} of {args.victim}", 60)
    tail_until = time.monotonic() + args.tail_s
    wait_for(lambda: time.monotonic() >= tail_until, "the episode's tail", args.tail_s + 5)
    return killed, restarted, camera.steps(episode) - 1


def warm_up(camera: Camera, actions: Stage, patience: float = 300.0) -> None:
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


def _restored_run(answers: dict[int, Seen], length: int) -> bool:
    newest = sorted(answers)[-length:]
    return len(newest) == length and all(answers[s].restored for s in newest)


def analyse(kill: Kill, answers: dict[int, Seen], sends: dict[str, dict[int, int]], published: list[int],
            events: list[dict]) -> Kill:
    """The per-kill numbers from the actions of its episode, the send stamps of every hop that came
    back (``Stages.sends``), the publish stamps of its steps and crt-vla's events."""
    ms = 1e6
    before = [s for s, a in answers.items() if a.restored and a.sent_unix_ns < kill.kill_unix_ns]
    after = [s for s, a in answers.items() if a.restored and a.sent_unix_ns > kill.restart_unix_ns]
    last_ok, back = max(before), min(after)
    outage = range(last_ok + 1, back)
    kill.outage_steps = len(outage)
    kill.unrestored = sum(1 for s in outage if s in answers and not answers[s].restored)
    kill.unrestored_after_restart = sum(1 for s in outage if s in answers and not answers[s].restored
                                        and answers[s].sent_unix_ns > kill.restart_unix_ns)
    kill.lost = sum(1 for s in outage if s not in answers)
    kill.in_flight = sum(1 for s in outage if s in answers and answers[s].restored)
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
    sent_before = [a.sent_unix_ns for a in answers.values() if a.sent_unix_ns < kill.restart_unix_ns]
    kill.last_action_ms = (max(sent_before) - kill.kill_unix_ns) / ms
    kill.down_published = sum(1 for stamp in published if kill.kill_unix_ns <= stamp < kill.restart_unix_ns)
    for field, node in (("raw_back_ms", "sim-bridge"), ("corrupted_back_ms", "corrupt-node"),
                        ("restored_back_ms", "crt-node"), ("action_back_ms", "crt-vla")):
        returns = [stamp for stamp in sends.get(node, {}).values() if stamp > kill.restart_unix_ns]
        if returns:
            setattr(kill, field, (min(returns) - kill.restart_unix_ns) / ms)
    for field, node in (("corrupted_missing", "corrupt-node"), ("restored_missing", "crt-node"),
                        ("action_missing", "crt-vla")):
        setattr(kill, field, _missing(sends.get(node, {}), kill))
    return kill


def _missing(sent: dict[int, int], kill: Kill) -> int:
    """The steps that never reached a stage (``sent``: step -> that stage's send stamp), between the
    last that did before the kill and the first that did after the restart."""
    before = [s for s, stamp in sent.items() if stamp < kill.kill_unix_ns]
    after = [s for s, stamp in sent.items() if stamp > kill.restart_unix_ns]
    if not before or not after:
        return 0
    return sum(1 for s in range(max(before) + 1, min(after)) if s not in sent)


def ready_stamps(log: Path, name: str) -> list[int]:
    """The Unix ns of every "<name> ready" line in a node's log (its first word: a UTC timestamp, as
    tracing writes it and the router program here does)."""
    if not log.exists():
        return []
    stamps = []
    for line in log.read_text(errors="replace").splitlines():
        line = re.sub(r"\x1b\[[0-9;]*m", "", line)
        if f"{name} ready" in line:
            when = datetime.fromisoformat(line.split()[0].replace("Z", "+00:00"))
            stamps.append(int(when.timestamp() * 1e9))
    return stamps


# Every per-kill number the summary takes medians and maxima of.
FIELDS = ["detection_ms", "first_fallback_ms", "loss_wait_ms", "back_event_after_restart_ms", "ready_after_restart_ms",
          "last_action_ms", "raw_back_ms", "corrupted_back_ms", "restored_back_ms", "action_back_ms",
          "restored_after_restart_ms", "outage_steps", "unrestored", "unrestored_after_restart", "lost", "in_flight",
          "longest_gap", "down_published", "corrupted_missing", "restored_missing", "action_missing"]


def summary(kills: list[Kill], period_ms: float) -> dict:
    def stats(name: str) -> dict:
        values = [getattr(k, name) for k in kills if getattr(k, name) is not None]
        if not values:
            return {"n": 0}
        return {"n": len(values), "median": statistics.median(values), "max": max(values), "min": min(values),
                "sum": sum(values)}

    out = {name: stats(name) for name in FIELDS}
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


def add_graph_arguments(parser: argparse.ArgumentParser) -> None:
    """The graph's own settings, shared with bench/wire_faults.py: task and frames, corruption,
    model, and crt-vla's policy and failover deadline."""
    parser.add_argument("--task", default="metaworld/button-press-topdown-v3")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--corruption", default="gaussian-noise:0.2")
    parser.add_argument("--model", type=Path, default=REPO / "models/metaworld.onnx")
    parser.add_argument("--crt-threads", type=int, default=1)
    parser.add_argument("--deadline-periods", type=float, default=2.0, help="crt-vla's --loss-deadline-periods")
    parser.add_argument("--policy.path", dest="policy_path", type=Path,
                        default=REPO / "sim-bridge/checkpoints/metaworld-pixel")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--victim", choices=VICTIMS, default="crt-node", help="the process killed and restarted")
    parser.add_argument("--kills", type=int, default=24)
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--down-s", type=float, default=1.0, help="the victim stays dead this long")
    parser.add_argument("--warm-s", type=float, default=2.0, help="healthy steps before each kill, in seconds")
    parser.add_argument("--tail-s", type=float, default=1.0, help="steps after the return, in seconds")
    add_graph_arguments(parser)
    parser.add_argument("--client-config", type=Path, default=CLIENT_CONFIG,
                        help="--victim router: every client's Zenoh config (its connect endpoint is replaced)")
    parser.add_argument("--profile", choices=("release", "debug"), default="release",
                        help="which build of the Rust nodes (crt_bridge.binaries.rust_binary)")
    parser.add_argument("--bin-dir", help="where the Rust nodes are (overrides --profile)")
    parser.add_argument("--out", type=Path, help="the markdown report; the raw JSON goes beside it")
    args = parser.parse_args()
    if args.kills < 1 or not 1 <= args.rate_hz <= 240:
        parser.error("--kills must be >= 1 and --rate-hz in [1, 240]")

    print(f"rendering {args.size}² frames of {args.task} ...", file=sys.stderr, flush=True)
    frames = render_episode(args.task, args.size, 150, seed=0)
    logs = Path(tempfile.mkdtemp(prefix=f"crt-recovery-{args.victim}-"))
    record = logs / "crt-vla.jsonl"
    bus = Bus(router=args.victim == "router", port=free_port(), client_config=args.client_config)
    nodes = Nodes(args, bus, logs, record)
    kills: list[Kill] = []
    health: dict = {}
    session = camera = None
    started = time.monotonic()
    try:
        if bus.router:
            nodes.start_all()  # the router first: this script is its client
            session = bus.open()
        else:
            session = bus.open()  # first on the port: the rendezvous is this script's
            nodes.start_all()
        camera = Camera(session, args.task, frames, args.rate_hz)
        stages = Stages.watch(session)
        camera.start()
        warm_up(camera, stages.actions)
        for index in range(args.kills):
            kills.append(Kill(index, *run_kill(index, camera, stages.actions, nodes, args)))
            print(f"kill {index + 1}/{args.kills} of {args.victim} done", file=sys.stderr, flush=True)
        camera.stop()
        for node in ("crt-vla", "crt-node", "corrupt-node"):
            health[node] = _health(session, node)
        node_report = nodes.report(health)
    finally:
        if camera is not None:
            camera.stop()
        nodes.stop()
        if session is not None:
            session.close()
    wall = time.monotonic() - started
    events = [json.loads(line) for line in record.read_text().splitlines()]
    events = [e for e in events if "event" in e]
    ready = nodes.ready(args.victim)
    for kill in kills:
        published = [stamp for (episode, _), stamp in camera.published.items() if episode == kill.episode]
        analyse(kill, stages.actions.of(kill.episode), stages.sends(kill.episode), published,
                [e for e in events if e["episode"] == kill.episode])
        after = [stamp for stamp in ready if stamp > kill.restart_unix_ns]
        if after:
            kill.ready_after_restart_ms = (after[0] - kill.restart_unix_ns) / 1e6
    period_ms = 1e3 / args.rate_hz
    published = len(camera.published)
    stamps = sorted(camera.published.values())
    binary = nodes.binary("crt-node")
    result = {
        "command": " ".join(["bench/recovery.py", *sys.argv[1:]]), "victim": args.victim,
        "bus": "router" if bus.router else "loopback", "client_config": str(bus.client_config) if bus.router else None,
        "date": time.strftime("%Y-%m-%d"), "rate_hz": args.rate_hz, "period_ms": period_ms,
        "achieved_hz": (published - 1) / ((stamps[-1] - stamps[0]) / 1e9),
        "late_ticks": camera.late_ticks, "published": published, "wall_s": round(wall, 1),
        "task": args.task, "size": args.size, "corruption": args.corruption, "model": str(args.model),
        "policy": str(args.policy_path), "down_s": args.down_s, "deadline_periods": args.deadline_periods,
        "binaries": str(binary.parent), "profile": profile_of(binary), "load_average": os.getloadavg(),
        "summary": summary(kills, period_ms), "nodes": node_report, "kills": [asdict(k) for k in kills],
        "health": health,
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
    return {"pid": report.pid, "settings": dict(report.settings),
            "messages": {"arrived": report.messages.arrived, "accepted": report.messages.accepted,
                         "dropped": report.messages.dropped, "out": report.messages.out},
            "latency": {span.name: {"p50_ms": span.p50_us / 1e3, "p99_ms": span.p99_us / 1e3}
                        for span in report.latency}}


# The table of each victim: (label, field, unit). What is not a victim's concern is left out (the
# failover's numbers when no frame reaches crt-vla; the last action when fallback actions go on).
OUTAGE_ROWS = [
    ("outage steps (no restored action)", "outage_steps", "steps"),
    ("of which served unrestored", "unrestored", "steps"),
    ("of which served unrestored after the restart", "unrestored_after_restart", "steps"),
    ("of which lost (no action)", "lost", "steps"),
    ("of which restored all the same (in flight at the kill)", "in_flight", "steps"),
    ("longest run of steps without an action", "longest_gap", "steps"),
]
ROWS = {
    "crt-node": [
        ("detection: kill -> restorer-lost", "detection_ms", "ms"),
        ("kill -> first action from a corrupted frame", "first_fallback_ms", "ms"),
        ("missing step's corrupted frame -> restorer-lost", "loss_wait_ms", "ms"),
        ("restart -> crt-node ready (its log: ONNX Runtime and model loaded)", "ready_after_restart_ms", "ms"),
        ("restart -> first action from a restored frame", "restored_after_restart_ms", "ms"),
        ("restart -> restorer-back", "back_event_after_restart_ms", "ms"),
        *OUTAGE_ROWS,
        ("steps that never reached crt-node's output", "restored_missing", "steps"),
    ],
    "corrupt-node": [
        ("kill -> the last action (sent before the restart)", "last_action_ms", "ms"),
        ("restart -> corrupt-node ready (its log: on the bus)", "ready_after_restart_ms", "ms"),
        ("restart -> first raw frame the new corrupt-node got (its sim-bridge stamp)", "raw_back_ms", "ms"),
        ("restart -> first corrupted frame (corrupt-node's send)", "corrupted_back_ms", "ms"),
        ("restart -> first restored frame (crt-node's send)", "restored_back_ms", "ms"),
        ("restart -> first action", "action_back_ms", "ms"),
        ("restart -> first action from a restored frame", "restored_after_restart_ms", "ms"),
        ("steps published while corrupt-node was down", "down_published", "steps"),
        *OUTAGE_ROWS,
        ("steps that never reached corrupt-node's output", "corrupted_missing", "steps"),
        ("steps that never reached crt-node's output", "restored_missing", "steps"),
    ],
    "router": [
        ("kill -> the last action (sent before the restart)", "last_action_ms", "ms"),
        ("restart -> router ready (its log: zenoh.open returned)", "ready_after_restart_ms", "ms"),
        ("restart -> first raw frame through the router to corrupt-node (its sim-bridge stamp)", "raw_back_ms",
         "ms"),
        ("restart -> first corrupted frame (corrupt-node's send)", "corrupted_back_ms", "ms"),
        ("restart -> first restored frame (crt-node's send)", "restored_back_ms", "ms"),
        ("restart -> first action (crt-vla's send)", "action_back_ms", "ms"),
        ("restart -> first action from a restored frame", "restored_after_restart_ms", "ms"),
        ("steps published while the router was down", "down_published", "steps"),
        ("steps that never reached corrupt-node's output", "corrupted_missing", "steps"),
        ("steps that never reached crt-node's output", "restored_missing", "steps"),
        ("steps that never reached an action", "action_missing", "steps"),
        *OUTAGE_ROWS,
    ],
}


def _repo_relative(path: str) -> str:
    return str(Path(path).relative_to(REPO)) if Path(path).is_relative_to(REPO) else path


def render(result: dict) -> str:
    s, period, victim = result["summary"], result["period_ms"], result["victim"]

    def row(label: str, name: str, unit: str) -> str:
        cell = s[name]
        if not cell["n"]:
            return f"| {label} | -- | -- | 0 |"
        if unit == "ms":
            return (f"| {label} | {cell['median']:.0f} ms ({cell['median'] / period:.2f} periods) | "
                    f"{cell['max']:.0f} ms ({cell['max'] / period:.2f}) | {cell['n']} |")
        return f"| {label} | {cell['median']:g} | {cell['max']:g} | {cell['n']} |"

    kills = len(result["kills"])
    what = "Zenoh router" if victim == "router" else victim
    the = "the Zenoh router" if victim == "router" else victim
    if result["bus"] == "router":
        bus = ("Bus: the router deployment, a Zenoh router from the Python wheel on `deploy/zenoh/router.json5` "
               "(listener moved to a free port), every node and this script its client with "
               f"`{_repo_relative(result.get('client_config') or str(CLIENT_CONFIG))}` (`--connect` to that port). ")
    else:
        bus = "Bus: the loopback default on an isolated port, its rendezvous held by this script. "
    lines = [
        f"# Recovery from a killed {what} at {result['rate_hz']:g} Hz ({result['date']})",
        "",
        f"Command: `nice -n 19 .venv/bin/python {result['command']}`. {kills} kills, one per episode; "
        f"{the} down {result['down_s']:g} s each time, then restarted. {bus}Frames: {result['size']}² "
        f"`{result['task']}` (rendered once, replayed) -> corrupt-node `{result['corruption']}` -> crt-node "
        f"`{result['model']}` -> crt-vla (`{result['policy']}`, `--on-restorer-loss fallback`, deadline "
        f"{result['deadline_periods']:g} frame periods, the period measured) -> here. Binaries: "
        f"`{result['binaries']}` ({result['profile']}). Published {result['published']} frames "
        f"({result['achieved_hz']:.1f} Hz achieved, {result['late_ticks']} ticks over a period late); "
        f"load average at the end {', '.join(f'{x:.1f}' for x in result['load_average'])}.",
        "",
        "| per kill | median | max | n |",
        "|---|---:|---:|---:|",
        *(row(*spec) for spec in ROWS[victim]),
        "",
    ]
    if victim == "crt-node":
        lines.append(f"Detected {s['detected']} of {kills} kills; restorer-lost events per outage: "
                     f"{', '.join(map(str, s['outage_losses']))}. ")
    else:
        lines.append(f"crt-vla's restorer-lost events during the outages (crt-node ran throughout: an event is "
                     f"a corrupted frame that reached crt-vla while its restored one did not): "
                     f"{', '.join(map(str, s['outage_losses']))}; outage steps served unrestored: "
                     f"{s['unrestored']['sum']} in all ({s['unrestored_after_restart']['sum']} after the restart); "
                     f"steps lost in the outages: {s['lost']['sum']} in all. ")
    lines[-1] += (f"Outside the outages: of {s['healthy_steps']} steps, {s['healthy_missing']} got no action and "
                  f"{s['healthy_unrestored']} an action from a corrupted frame; crt-vla reported "
                  f"{s['false_losses']} losses while every node ran (false losses: a restored frame later than the "
                  "deadline, or none for that step).")
    nodes = "; ".join(
        f"{name}: started {n['starts']}x, {'running' if n['running'] else 'NOT running'} at the end"
        + ("" if n["same_pid"] is None else f", health pid {'=' if n['same_pid'] else '!='} the pid started last")
        for name, n in result["nodes"].items())
    lines += ["", f"Nodes (only the victim is restarted here): {nodes}."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
