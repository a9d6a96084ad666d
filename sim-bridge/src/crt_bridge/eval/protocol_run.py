"""``crt-eval --protocol FILE``: a protocol run, append-only and resumable.

Every finished episode is one line of ``OUT/episodes.jsonl`` (condition, task, episode id, scene,
scene hash, success, steps, timeouts, per-hop latency; on LIBERO the goal predicates met at the
end), written before the next one starts; a run
that is stopped starts again where it was, so a protocol of hours can span several sittings and
nothing is lost. A log belongs to one protocol file (its sha256): resuming under another is refused.
``results.json``, ``table.md`` and ``table.png`` are rewritten from the log after every condition
(:mod:`crt_bridge.eval.report`).

A run may be split into shards (``--shard I/N``), each its own process on its own bus port,
taking its share of the conditions (:class:`Shard`): the bus is lockstep, so one run keeps about
one core busy and a second shard uses the other. Shards share the folder: every read and write of the log and the
outputs holds a lock on it, and the outputs are always written from the whole log. A shard that has
finished its share helps with the others' unfinished conditions, from their last episode back, so
the run ends when the work does, not when the slowest share does. No two processes run one episode:
each episode is claimed in the folder before it runs (:class:`EpisodeLog`).

Before anything runs, the files the protocol names must have the sha256 it pins, and every node
found running must report (``NodeHealth``) the same model, detector, threshold, gate and policy;
within a task no scene may repeat (checked on the simulator's own placement, not on ids).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, open_session
from crt_bridge.bus.health import directory_sha256, file_sha256
from crt_bridge.bus.session import frame_pool
from crt_bridge.eval.graph import EvalError, Graph, GraphPlan
from crt_bridge.eval.host import this_host
from crt_bridge.eval.protocol import REPO, PlannedEpisode, Protocol
from crt_bridge.eval.report import bar_plot, markdown, summarize
from crt_bridge.eval.restorer import RestorerTally, crt_node_by_condition, totals
from crt_bridge.eval.run import RecordingActions
from crt_bridge.eval.table import Condition
from crt_bridge.sim import make_simulator
from crt_bridge.sim.bridge import Bridge, BridgeConfig

log = logging.getLogger("crt-eval")
LOG = "episodes.jsonl"
CLAIMS = ".running-episodes.json"  # beside the log while episodes run; gone when none does


def git_revision(out: Path | None = None) -> str:
    """HEAD, marked ``+uncommitted`` when tracked files differ from it; the run's own folder does
    not count (a resumed run's log is committed as it grows, and is always ahead of HEAD)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True).stdout.strip()

    revision = git("rev-parse", "--short", "HEAD") or "unknown"
    paths = ["--", "."]
    if out is not None and out.resolve().is_relative_to(REPO):
        paths.append(f":(exclude){out.resolve().relative_to(REPO)}")
    return revision + ("+uncommitted" if git("status", "--porcelain", "--untracked-files=no", *paths) else "")


@dataclasses.dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (from 1). The conditions are dealt to the shards like cards,
    turning at each end of the row (1, 2, 2, 1, 1, 2, ... for two): a protocol's list alternates
    unrestored and +crt conditions, and a +crt episode costs crt-node's time on top of the
    simulator's, so a plain deal would give one shard every unrestored row."""

    index: int = 1
    count: int = 1

    @classmethod
    def parse(cls, text: str) -> Shard:
        try:
            index, count = (int(part) for part in text.split("/"))
        except ValueError:
            raise ValueError(f"--shard {text!r}: write it I/N, e.g. 1/2") from None
        if not 1 <= index <= count:
            raise ValueError(f"--shard {text!r}: I must be between 1 and N")
        return cls(index, count)

    def owns(self, position: int) -> bool:
        turn, seat = divmod(position, self.count)
        return (seat if turn % 2 == 0 else self.count - 1 - seat) == self.index - 1

    def take(self, conditions: list[Condition]) -> list[Condition]:
        return [c for position, c in enumerate(conditions) if self.owns(position)]

    @property
    def name(self) -> str:
        return f"shard {self.index}/{self.count}"

    @property
    def logs(self) -> str:
        """Where in OUT/logs this shard's nodes write theirs (each shard runs its own nodes)."""
        return "" if self.count == 1 else f"shard-{self.index}-of-{self.count}"


def scene_hash(info: dict) -> str:
    """What makes two episodes the same scene: the simulator's placement (Meta-World's rand vec)."""
    placement = info.get("scene")
    if placement is None:
        raise EvalError("the simulator reported no scene placement: scenes cannot be checked distinct")
    return hashlib.sha256(json.dumps([round(v, 9) for v in placement]).encode()).hexdigest()[:16]


def _start_time(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, Linux's /proc), None where unknown: with
    the pid it tells the claimant from a later process given the same pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])  # field 22, counted after the command's ")"


def _alive(claim: dict) -> bool:
    """Whether the process that made ``claim`` still runs (one on another host is taken to)."""
    if claim["host"] != socket.gethostname():
        return True
    try:
        os.kill(claim["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    started = claim.get("started")
    return started is None or _start_time(claim["pid"]) in (None, started)


class EpisodeLog:
    """OUT/episodes.jsonl: read on start, appended to (and flushed) after every episode.

    Every process on the folder (the shards of a run) appends to the same file, and claims an
    episode in OUT/.running-episodes.json before it runs it (:meth:`claim_next`), both holding the
    folder's lock: so the shards can share out even one condition's episodes, and none is run twice.
    A claim is dropped when its episode is logged or its process ends; one left by a process that
    was killed is ignored once that process is gone. ``records`` is the log as last read."""

    def __init__(self, path: Path, protocol: Protocol):
        self.path = path
        self.claims = path.parent / CLAIMS
        self.protocol = protocol
        with self.locked():
            self._reload()

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Holds the run folder's lock (a flock on the folder itself, so no lock file is left)."""
        folder = os.open(self.path.parent, os.O_RDONLY)
        try:
            fcntl.flock(folder, fcntl.LOCK_EX)
            yield
        finally:
            os.close(folder)  # closing the descriptor releases the lock

    def read(self) -> list[dict]:
        """Every episode in the file now, this process's and the others' (call it holding :meth:`locked`)."""
        records = []
        if not self.path.exists():
            return records
        for number, line in enumerate(self.path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            record = json.loads(line)
            if record["protocol_sha256"] != self.protocol.sha256:
                raise EvalError(f"{self.path}:{number} belongs to another protocol (sha256 "
                                f"{record['protocol_sha256'][:16]}, this one {self.protocol.sha256[:16]}): "
                                "pick a new --out")
            records.append(record)
        keys = [_key(r) for r in records]
        if len(set(keys)) != len(keys):
            twice = sorted({k for k in keys if keys.count(k) > 1})
            raise EvalError(f"{self.path}: episodes logged twice, e.g. {twice[0]}: the table would count them twice")
        return records

    def _reload(self) -> None:
        self.records = self.read()
        self._done = {_key(r) for r in self.records}

    def done(self, condition: str, task: str, episode: int) -> bool:
        """Logged when the log was last read."""
        return (condition, task, episode) in self._done

    def claim_next(self, condition: str, planned: list[PlannedEpisode], *, from_end: bool = False
                   ) -> PlannedEpisode | None:
        """The first (or last) of ``planned`` that is neither logged nor claimed by a live process,
        claimed for this one; None when there is none."""
        with self.locked():
            self._reload()
            running = self._running()
            free = [e for e in planned if (condition, e.task, e.episode) not in self._done | running.keys()]
            if not free:
                return None
            pick = free[-1] if from_end else free[0]
            running[(condition, pick.task, pick.episode)] = {"pid": os.getpid(), "host": socket.gethostname(),
                                                             "started": _start_time(os.getpid())}
            self._write_running(running)
            return pick

    def release(self, condition: str, task: str, episode: int) -> None:
        """Drops this process's claim on an episode (it was logged, or it will not be)."""
        with self.locked():
            running = self._running()
            if running.get((condition, task, episode), {}).get("pid") == os.getpid():
                del running[(condition, task, episode)]
                self._write_running(running)

    def _running(self) -> dict[tuple[str, str, int], dict]:
        """The live claims (call it holding :meth:`locked`)."""
        if not self.claims.exists():
            return {}
        entries = json.loads(self.claims.read_text())
        return {(e["condition"], e["task"], e["episode"]): {k: e.get(k) for k in ("pid", "host", "started")}
                for e in entries if _alive(e)}

    def _write_running(self, running: dict[tuple[str, str, int], dict]) -> None:
        if not running:
            self.claims.unlink(missing_ok=True)
            return
        entries = [{"condition": c, "task": t, "episode": e} | who for (c, t, e), who in sorted(running.items())]
        self.claims.write_text(json.dumps(entries, indent=1) + "\n")

    def append(self, record: dict) -> None:
        """Logs one finished episode; refuses one already logged, and a scene its (condition, task)
        has had, against the whole log as it is now."""
        key = _key(record)
        with self.locked():
            self._reload()
            if key in self._done:
                raise EvalError(f"{self.path}: {key[0]} {key[1]} episode {key[2]} is already in the log: "
                                "another process ran it without claiming it")
            for other in self.records:
                if (other["condition"], other["task"], other["scene_hash"]) == (key[0], key[1], record["scene_hash"]):
                    raise EvalError(f"{record['task']}: episode {record['episode']} is the scene of episode "
                                    f"{other['episode']} again (hash {record['scene_hash']}): the protocol's "
                                    "scenes must be distinct")
            with self.path.open("a") as handle:
                handle.write(json.dumps(record, sort_keys=True) + "\n")
            self.records.append(record)
            self._done.add(key)


def _key(record: dict) -> tuple[str, str, int]:
    return record["condition"], record["task"], record["episode"]


def check_pinned_files(protocol: Protocol) -> None:
    """The policy, CRT and detector on disk are the ones the protocol pins."""
    pinned = [("policy", protocol.policy_path, protocol.policy_sha256, directory_sha256)]
    if protocol.model is not None:
        pinned.append(("crt.model", protocol.model, protocol.model_sha256, file_sha256))
    if protocol.gated:
        pinned.append(("crt.detector", protocol.detector, protocol.detector_sha256, file_sha256))
    for what, path, wanted, digest in pinned:
        if not path.exists():
            raise EvalError(f"{what} {path} does not exist")
        got = digest(path)
        if got != wanted:
            raise EvalError(f"{what} {path} has sha256 {got}, the protocol pins {wanted}: this protocol is for "
                            "another file (write a new protocol for a new model; never edit a test protocol)")


def check_policy_view(policy_path: Path, camera_placement: str) -> None:
    """A policy trained here is run with its camera where its demonstrations' camera stood: a
    pixel policy shown another view fails for that reason alone, which the table would wrongly
    blame on nothing. The record is its ``training.json``: beside the weights, in a shipped
    checkpoint's ``provenance/``, or for a snapshot (``RUN/epochs/NNN``) in its run's folder.
    Policies without one (a hub checkpoint) are not checked."""
    from crt_bridge.vla.dataset import camera_placements_of

    candidates = [policy_path / "training.json", policy_path / "provenance" / "training.json"]
    if policy_path.parent.name == "epochs":
        candidates.append(policy_path.parent.parent / "training.json")
    for candidate in candidates:
        if candidate.is_file():
            data = json.loads(candidate.read_text()).get("data", {})
            break
    else:
        return
    placement = data.get("camera_placement")
    if placement is None:  # trained before the setting was recorded in training.json
        collects = data.get("collect")
        placement = next(iter(camera_placements_of(collects if isinstance(collects, list) else [collects])), None)
    if placement is not None and placement != camera_placement:
        raise EvalError(f"{policy_path} learned from frames with the {placement!r} camera placement; this run "
                        f"places the camera {camera_placement!r} (a protocol's camera_placement, crt-eval's "
                        "--camera-placement)")


def run_protocol(protocol: Protocol, out: Path, *, zenoh_port: int, bin_dir: str | None, crt_threads: int,
                 action_timeout_s: float, on_episode: Callable[[str, int], None] = lambda name, n: None,
                 shard: Shard = Shard()) -> dict:
    """Runs every episode of the shard's conditions not yet in the log; returns results.json's
    content (of the whole log: every shard's episodes)."""
    check_pinned_files(protocol)
    if protocol.camera_placement is not None:  # Meta-World's setting; LIBERO's cameras are its scenes'
        check_policy_view(protocol.policy_path, protocol.camera_placement)
    revision = git_revision(out)  # of the code that runs: taken once, before anything runs
    out.mkdir(parents=True, exist_ok=True)
    episode_log = EpisodeLog(out / LOG, protocol)
    conditions = protocol.conditions()
    episodes = protocol.episodes()
    if all(episode_log.done(c.name, e.task, e.episode) for c in conditions for e in episodes):
        # Nothing to run: start no node (they would only add their logs), rewrite the outputs.
        log.info("every episode is in %s: the outputs are rewritten, nothing runs", out / LOG)
        return write_whole_outputs(protocol, conditions, episode_log, {}, out, revision)
    mine = shard.take(conditions)
    plan = GraphPlan(
        zenoh_port=zenoh_port, corruption_seed=protocol.corruption_seed, needs_crt=protocol.model is not None,
        model=protocol.model,
        gate="always", detector=protocol.detector, threshold=protocol.threshold, crt_threads=crt_threads,
        policy_path=protocol.policy_path, bin_dir=bin_dir, logs=out / "logs" / shard.logs,
    )
    # This shard's share in the order it runs it, then the others' conditions in the reverse of
    # theirs, each from its last episode back: the help goes where their shards arrive last.
    others = [c for c in conditions if c not in mine]
    work = [(c, False) for c in gate_order(mine)] + [(c, True) for c in reversed(gate_order(others))]
    session = open_session(port=zenoh_port)
    graph = Graph(session, plan)
    sims: dict = {}
    nodes: dict[str, dict] = {}
    try:
        graph.ensure()
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge", shm=frame_pool())
        actions = RecordingActions(LatestSubscriber.actions(session, keys.ACTION))
        restorer = RestorerTally(session, crt_node=plan.needs_crt)
        if not frames.wait_for_subscriber(30):
            raise EvalError("nobody subscribes robot/cam/raw (corrupt-node?)")
        bridge_config = BridgeConfig(action_timeout_s=action_timeout_s, max_steps=protocol.max_steps)
        for condition, helping in work:
            if all(episode_log.done(condition.name, e.task, e.episode) for e in episodes):
                continue  # as the log was last read; _run_condition claims what is still free
            gate = gate_of(condition)
            if gate != graph.plan.gate:
                graph.restart_crt_node(dataclasses.replace(graph.plan, gate=gate))
            nodes.setdefault(gate, graph.identities())
            if helping:
                log.info("%s: this shard's share is done; helping with %s from its last episode back",
                         shard.name, condition.name)
            _run_condition(condition, episodes, protocol, graph, frames, actions, restorer, sims, bridge_config,
                           episode_log, on_episode, from_end=helping)
            write_whole_outputs(protocol, conditions, episode_log, nodes, out, revision)
    finally:
        for sim in sims.values():
            sim.close()
        graph.stop()
        session.close()
    return write_whole_outputs(protocol, conditions, episode_log, nodes, out, revision)


def write_whole_outputs(protocol: Protocol, conditions: list[Condition], episode_log: EpisodeLog,
                        nodes: dict[str, dict], out: Path, revision: str) -> dict:
    """The outputs of every shard's episodes, written holding the folder's lock. The nodes a shard
    saw are added to those already recorded (shards run the same pinned files, so a gate's
    entry is the same whoever wrote it), and so is this process's host to the hosts of the
    sittings before (a record carries only its host's id)."""
    host, description = this_host()
    hosts = {host: description}
    with episode_log.locked():
        recorded = out / "results.json"
        if recorded.exists():
            earlier = json.loads(recorded.read_text())
            if earlier.get("protocol_sha256") == protocol.sha256:
                nodes = earlier.get("nodes", {}) | nodes
                hosts = {h: {k: v for k, v in d.items() if k != "episodes"}
                         for h, d in earlier.get("hosts", {}).items()} | hosts
        return write_outputs(protocol, conditions, episode_log.read(), nodes, out, revision, hosts)


def _run_condition(condition: Condition, episodes: list[PlannedEpisode], protocol: Protocol, graph: Graph, frames,
                   actions: RecordingActions, restorer: RestorerTally, sims: dict, bridge_config: BridgeConfig,
                   episode_log: EpisodeLog, on_episode, *, from_end: bool) -> None:
    """Runs the condition's ``episodes`` that no process has logged or claimed, claiming each
    before it runs (the first free one, or with ``from_end`` the last)."""
    planned = episode_log.claim_next(condition.name, episodes, from_end=from_end)
    if planned is None:
        return
    graph.configure(condition)

    def bridge_for(task: str) -> Bridge:
        if task not in sims:
            sims[task] = make_simulator(task, seed=protocol.scene_seeds[0], width=protocol.size,
                                        height=protocol.size, cameras=protocol.cameras,
                                        render_quality=protocol.render_quality,
                                        camera_placement=protocol.camera_placement)
        return Bridge(sims[task], frames, actions, protocol.scene_seeds[0], bridge_config)

    try:
        try:
            bridge_for(planned.task).warm_up()
        except TimeoutError as err:
            raise EvalError(f"{condition.name}: {err}") from err
        restorer.start()
        while planned is not None:
            bridge = bridge_for(planned.task)
            actions.restart()
            started = time.monotonic()
            result = json.loads(bridge.run_episode(planned.episode, (planned.scene.seed, planned.scene.variation))
                                .to_json())
            record = _record(protocol, condition, planned, result, bridge.initial_info, actions,
                             time.monotonic() - started)
            episode_log.append(record | restorer.episode())
            episode_log.release(condition.name, planned.task, planned.episode)
            on_episode(condition.name, len(episode_log.records))
            planned = episode_log.claim_next(condition.name, episodes, from_end=from_end)
    finally:
        if planned is not None:  # stopped mid-episode: another process (or a resume) may run it
            episode_log.release(condition.name, planned.task, planned.episode)


def gate_of(condition: Condition) -> str:
    """The crt-node gate a condition runs under (an unrestored one does not care: "always")."""
    return condition.gate if condition.restored else "always"


def gate_order(conditions: list[Condition]) -> list[Condition]:
    """The order a shard runs conditions in: every "always" one, then the gated ones, so crt-node
    restarts once for the gate."""
    return sorted(conditions, key=lambda c: gate_of(c) != "always")


def _record(protocol: Protocol, condition: Condition, planned: PlannedEpisode, result: dict, info: dict,
            actions: RecordingActions, wall_s: float) -> dict:
    return {
        "protocol": protocol.name, "protocol_sha256": protocol.sha256, "condition": condition.name,
        "task": planned.task, "episode": planned.episode, "scene_seed": planned.scene.seed,
        "variation": planned.scene.variation, "scene_hash": scene_hash(info), "success": bool(result["success"]),
        "steps": result["steps"], "timeouts": result["timeouts"], "stale_actions": result["stale_actions"],
        "ended_by": result["ended_by"], "wall_s": round(wall_s, 3), "host": this_host()[0],
        **({"goals_met": result["goals_met"], "goals": result["goals"]} if result.get("goals") else {}),
        "latency_ms": {row["segment"]: {"p50": round(row["p50_ms"], 3), "p99": round(row["p99_ms"], 3)}
                       for row in actions.latencies.summary()},
    }


def write_outputs(protocol: Protocol, conditions: list[Condition], records: list[dict], nodes: dict,
                  out: Path, revision: str, hosts: dict[str, dict] | None = None) -> dict:
    """results.json from the log, then table.md and table.png from results.json. ``hosts``
    describes host ids; only the hosts the log's episodes name are kept, with their counts."""
    names = [c.name for c in conditions]
    wall = {name: sum(r["wall_s"] for r in records if r["condition"] == name) for name in names}
    count = {name: sum(1 for r in records if r["condition"] == name) for name in names}
    results = {
        "protocol": protocol.source | {"name": protocol.name, "tasks": protocol.tasks},
        "protocol_sha256": protocol.sha256,
        "git_revision": revision,
        "nodes": nodes,
        "episodes": len(records),
        "timeouts": sum(r["timeouts"] for r in records),
        **totals(records),
        "crt_node_by_condition": crt_node_by_condition(names, records),
        "episodes_per_minute": {name: round(60 * count[name] / wall[name], 2) if wall[name] else None
                                for name in names},
        "summary": summarize(names, records),
        **hosts_of(records, hosts or {}),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    render(out)
    return results


def hosts_of(records: list[dict], described: dict[str, dict]) -> dict:
    """results.json's ``hosts``: each host id the episodes name, its description where one is
    known, and the episodes that ran there per condition (logs from before hosts were recorded
    have none, counted as ``episodes_without_host``)."""
    hosts: dict[str, dict] = {}
    for record in records:
        if "host" in record:
            entry = hosts.setdefault(record["host"], described.get(record["host"], {}) | {"episodes": {}})
            entry["episodes"][record["condition"]] = entry["episodes"].get(record["condition"], 0) + 1
    unrecorded = sum("host" not in r for r in records)
    return ({"hosts": hosts} if hosts else {}) | ({"episodes_without_host": unrecorded} if unrecorded else {})


def render(out: Path) -> None:
    """table.md and table.png of the results.json in ``out`` (what the committed-table test checks)."""
    results = json.loads((out / "results.json").read_text())
    (out / "table.md").write_text(markdown(results))
    bar_plot(results, out / "table.png")
