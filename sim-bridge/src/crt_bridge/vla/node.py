"""``crt-vla``: a LeRobot policy acting on the frames it receives over Zenoh.

    crt-vla --policy.path sim-bridge/checkpoints/metaworld-pixel --input-key robot/cam/restored
    HF_HUB_OFFLINE=0 crt-vla --policy.path lerobot/smolvla_base ...      # a hub id, where there is a hub

Per frame: the frame's cameras and state go onto the policy's input features
(:mod:`crt_bridge.vla.features`), through the policy's own pre-processor, ``select_action``, its
post-processor, and out as the ``crt.v1.Action`` of that (episode, step), carrying the frame's hops
plus this node's. The policy (and its processors) are reset at every episode's first frame
(:mod:`crt_bridge.vla.policy` loads it and acts).

The node's shape is every node's: its configuration is a queryable on ``robot/config/vla``
(a ``crt.v1.VlaConfig``: the frame key to act on; an empty query reports the one in force), so an
evaluation moves between clean / corrupted / restored without reloading the policy; its health is
a ``crt.v1.NodeHealth`` on ``robot/health/crt-vla`` (the policy it runs and that policy's hash,
frames answered, failed, policy-step latency).

On ``robot/cam/restored`` the node also subscribes ``robot/cam/corrupted``, so that a crt-node that
dies mid-episode does not starve the policy. A step's restored frame is missing when it has not
come two frame periods (``--loss-deadline-periods``) after that step's corrupted frame arrived, the
period measured from the frames or given (``--frame-period-ms``); then ``--on-restorer-loss
fallback`` (the default) acts on the corrupted frame, ``hold`` acts on nothing for that step,
``stop`` stops the node (exit status 3) and says why (:mod:`crt_bridge.vla.failover` decides,
:mod:`crt_bridge.vla.inputs` subscribes). Every loss and return is logged, a line of ``--record``,
and counted in the health settings (``restorer_losses``, ``restorer_returns``, ``fallback_frames``,
...); an action computed from a corrupted frame carries that frame's hops, so it has no crt-node hop.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError

from crt_bridge.bus import (
    HopPublisher,
    action_for,
    add_bus_arguments,
    keys,
    now_unix_ns,
    open_session_from_args,
)
from crt_bridge.bus.health import HealthServer, component, counters, latency_summary
from crt_bridge.bus.hops import HopLatencies
from crt_bridge.bus.wire import NodeHealth, VlaConfig
from crt_bridge.logs import setup_logging
from crt_bridge.vla.failover import (
    DEADLINE_PERIODS,
    FALLBACK,
    POLICIES,
    STOPPED,
    Event,
    Failover,
    FailoverCounts,
    Pick,
)
from crt_bridge.vla.features import FeatureMappingError, parse_camera_map
from crt_bridge.vla.inputs import KeyInput, RestoredInput
from crt_bridge.vla.policy import Actor, LoadedPolicy, PolicyLoadError, load_policy

log = logging.getLogger("crt-vla")

NODE = "crt-vla"
INPUT_KEYS = (keys.CAM_RAW, keys.CAM_CORRUPTED, keys.CAM_RESTORED)
# Policy-step times kept for the health report's percentiles: the newest ones, a bounded window.
LATENCY_WINDOW = 10_000
MAX_CONFIG_BYTES = 4096
# The exit status of a node stopped by --on-restorer-loss stop (2 is a usage or loading error).
EXIT_STOPPED = 3


class PolicyNode:
    """The bus side of the policy: the frame input (switchable), actions out, config and health
    queryables. The input is swapped under a lock, between two frames."""

    def __init__(self, session, loaded: LoadedPolicy, input_key: str, action_key: str,
                 on_restorer_loss: str = FALLBACK, frame_period_s: float | None = None,
                 deadline_periods: float = DEADLINE_PERIODS):
        self.session = session
        self.loaded = loaded
        self.actor = Actor(loaded)
        self.answered = 0
        self.failed = 0
        self.policy_us: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.hop_nodes: dict[str, int] = {}
        self.on_restorer_loss = on_restorer_loss
        self.frame_period_s = frame_period_s
        self.deadline_periods = deadline_periods
        # One tally for the node's life, across input switches (crt-eval takes differences).
        self.failover_counts = FailoverCounts()
        self._lock = threading.Lock()
        self._input = self._open(input_key)
        self._policy = component("policy", loaded.type, loaded.path)
        self._config = session.declare_queryable(keys.CONFIG_VLA, self._on_config)
        self._health = HealthServer(session, NODE, NODE, self._report, now_unix_ns())
        self.actions = HopPublisher(session, action_key, NODE)

    def _open(self, key: str) -> KeyInput | RestoredInput:
        if key != keys.CAM_RESTORED:
            return KeyInput(self.session, key)
        failover = Failover(self.on_restorer_loss, self.frame_period_s, self.deadline_periods,
                            counts=self.failover_counts)
        return RestoredInput(self.session, failover)

    @property
    def input_key(self) -> str:
        return self._input.key

    def _on_config(self, query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        with self._lock:
            if payload:
                try:
                    if len(payload) > MAX_CONFIG_BYTES:
                        raise ValueError(f"{len(payload)} bytes, more than {MAX_CONFIG_BYTES}")
                    wanted = VlaConfig.FromString(payload).input_key
                    if wanted not in INPUT_KEYS:
                        raise ValueError(f"input_key must be one of {INPUT_KEYS}, not {wanted!r}")
                except (DecodeError, ValueError) as err:
                    log.warning("refused a config query: %s", err)
                    query.reply_err(f"bad VlaConfig: {err}")
                    return
                if wanted != self._input.key:
                    old = self._input
                    self._input = self._open(wanted)
                    old.undeclare()
                    log.info("now acting on %s", wanted)
            query.reply(keys.CONFIG_VLA, VlaConfig(input_key=self._input.key).SerializeToString())

    def _report(self) -> NodeHealth:
        with self._lock:
            frames = self._input
        return NodeHealth(
            inputs=frames.keys, outputs=[self.actions.key],
            messages=counters(frames.stats, out=self.answered, failed=self.failed),
            components=[self._policy], latency=[latency_summary("policy", list(self.policy_us))],
            settings={"episodes": str(self.actor.resets), "on_restorer_loss": self.on_restorer_loss,
                      **self.failover_counts.settings(), **frames.settings()},
        )

    def next_items(self, timeout: float) -> list[Pick | Event]:
        """What to do next: frames to act on and failover events, in order ([] after ``timeout``)."""
        with self._lock:
            frames = self._input
        return frames.next(timeout=timeout)

    def answer(self, received) -> float | None:
        """Acts on one frame and publishes the action; returns the policy step in ms (None: failed)."""
        frame = received.message
        started = time.perf_counter()
        try:
            vector = self.actor.act(frame)
        except FeatureMappingError as err:
            self.failed += 1
            log.warning("episode %d step %d: %s", frame.episode, frame.step, err)
            return None
        policy_ms = 1e3 * (time.perf_counter() - started)
        self.actions.publish(action_for(frame, vector.tolist()), received.recv_unix_ns)
        self.answered += 1
        self.policy_us.append(policy_ms * 1e3)
        for hop in frame.hops:
            self.hop_nodes[hop.node] = self.hop_nodes.get(hop.node, 0) + 1
        return policy_ms

    def close(self) -> None:
        self._config.undeclare()
        self._health.undeclare()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", required=True,
                   help="LeRobot checkpoint directory, or a hub id (resolved from the cache when HF_HUB_OFFLINE=1)")
    p.add_argument("--input-key", default=keys.CAM_RESTORED, choices=INPUT_KEYS, help="which frames to act on")
    p.add_argument("--on-restorer-loss", choices=POLICIES, default=FALLBACK,
                   help="on robot/cam/restored, when a step's restored frame is late: act on its "
                   "corrupted frame, act on nothing for it, or stop the node (exit 3)")
    p.add_argument("--frame-period-ms", type=float,
                   help="the camera's frame period, for the restorer-loss deadline (default: measured from the "
                   "corrupted frames' arrivals, 500 ms until five intervals are measured)")
    p.add_argument("--loss-deadline-periods", type=float, default=DEADLINE_PERIODS,
                   help=f"a restored frame is missing this many frame periods after its corrupted frame arrived "
                   f"(at most {DEADLINE_PERIODS:g})")
    p.add_argument("--action-key", default=keys.ACTION)
    p.add_argument("--camera-map", action="append", default=[], metavar="FEATURE=CAMERA",
                   help="feed a policy image feature from a frame camera (e.g. image=agentview)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--count", type=int, help="answer this many frames, then exit")
    p.add_argument("--idle-timeout-s", type=float, help="exit after this long without a frame")
    p.add_argument("--record", type=Path, help="append one JSON line per answered frame (hops, timings, the key "
                   "it came on) and one per restorer loss, return or stop")
    p.add_argument("--latency-out", type=Path, help="write the per-hop latency summary (JSON) here on exit (the "
                   "per-hop samples are kept only with this option, at most 100 000 per hop)")
    add_bus_arguments(p)
    return p


class Record:
    """``--record``: one JSON line per answered frame, and one per failover event, flushed as written."""

    def __init__(self, path: Path | None):
        self._file = path.open("a") if path else None

    def frame(self, node: PolicyNode, pick: Pick, policy_ms: float) -> None:
        frame = pick.received.message
        self._write({"task": frame.task, "episode": frame.episode, "step": frame.step, "key": node.input_key,
                     "acted_on": pick.key, "hops": [hop.node for hop in frame.hops],
                     "inference_ms": round(policy_ms, 3), "sent_unix_ns": now_unix_ns()})

    def event(self, node: PolicyNode, event: Event) -> None:
        self._write({"event": event.what, "episode": event.episode, "step": event.step,
                     "unix_ns": event.unix_ns, "waited_ms": event.waited_ms, "on_restorer_loss": node.on_restorer_loss,
                     "detail": event.detail})

    def _write(self, line: dict) -> None:
        if self._file:
            self._file.write(json.dumps(line) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file:
            self._file.close()


def serve(node: PolicyNode, args, record: Record, latencies: HopLatencies | None) -> int:
    """Acts on frames until --count, --idle-timeout-s, Ctrl-C or a stop; returns the exit status."""
    idle_since = time.monotonic()
    while args.count is None or node.answered < args.count:
        items = node.next_items(timeout=0.2)
        if not items:
            if args.idle_timeout_s is not None and time.monotonic() - idle_since > args.idle_timeout_s:
                log.info("no frame for %.1f s; exiting", args.idle_timeout_s)
                break
            continue
        idle_since = time.monotonic()
        for item in items:
            if isinstance(item, Pick):
                policy_ms = node.answer(item.received)
                if policy_ms is not None:
                    if latencies is not None:
                        latencies.add(item.received.message.hops, item.received.recv_unix_ns)
                    record.frame(node, item, policy_ms)
                continue
            log.log(logging.ERROR if item.what == STOPPED else logging.WARNING, "%s at episode %d step %d: %s",
                    item.what, item.episode, item.step, item.detail)
            record.event(node, item)
            if item.what == STOPPED:  # the failover decides nothing more after it
                print(f"crt-vla: stopped: {item.detail}", file=sys.stderr, flush=True)
                return EXIT_STOPPED
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(log.name)
    if args.frame_period_ms is not None and not 0 < args.frame_period_ms <= 60_000:
        print(f"crt-vla: --frame-period-ms must be in (0, 60000], not {args.frame_period_ms}", file=sys.stderr)
        return 2
    if not 0 < args.loss_deadline_periods <= DEADLINE_PERIODS:
        print(f"crt-vla: --loss-deadline-periods must be in (0, {DEADLINE_PERIODS:g}], not "
              f"{args.loss_deadline_periods}", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        loaded = load_policy(args.policy_path, device=args.device, camera_map=parse_camera_map(args.camera_map))
    except (PolicyLoadError, FeatureMappingError) as err:
        print(f"crt-vla: {err}", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(args.threads)
    # Only for --latency-out: collected always, the samples (about 33 B per hop segment per frame) grew
    # the node by up to 0.4 MiB a minute at 30 Hz, to ~23 MiB (bench/results/python-rss-2026-12-16.md).
    latencies = HopLatencies(receiver=NODE) if args.latency_out else None
    record = Record(args.record)
    session = open_session_from_args(args)
    period_s = args.frame_period_ms / 1e3 if args.frame_period_ms is not None else None
    node = PolicyNode(session, loaded, args.input_key, args.action_key, args.on_restorer_loss, period_s,
                      args.loss_deadline_periods)
    print(f"crt-vla: {loaded.type} policy from {loaded.path} acting on {args.input_key} -> {args.action_key} "
          f"(on restorer loss: {args.on_restorer_loss})", file=sys.stderr, flush=True)
    status = 0
    try:
        status = serve(node, args, record, latencies)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
        session.close()
        record.close()
        if latencies is not None:
            args.latency_out.write_text(json.dumps(latencies.summary(), indent=2) + "\n")
        ms = np.array(node.policy_us or [0.0]) / 1e3
        log.info("answered %d frames (%d failed, %d episodes; %s); policy step p50 %.1f ms; hops seen %s",
                 node.answered, node.failed, node.actor.resets, node.failover_counts.settings(),
                 float(np.median(ms)), node.hop_nodes)
    return status


if __name__ == "__main__":
    sys.exit(main())
