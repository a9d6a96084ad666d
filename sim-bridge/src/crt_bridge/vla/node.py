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
    LatestSubscriber,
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
from crt_bridge.vla.features import FeatureMappingError, parse_camera_map
from crt_bridge.vla.policy import Actor, LoadedPolicy, PolicyLoadError, load_policy

log = logging.getLogger("crt-vla")

NODE = "crt-vla"
INPUT_KEYS = (keys.CAM_RAW, keys.CAM_CORRUPTED, keys.CAM_RESTORED)
# Policy-step times kept for the health report's percentiles: the newest ones, a bounded window.
LATENCY_WINDOW = 10_000
MAX_CONFIG_BYTES = 4096


class PolicyNode:
    """The bus side of the policy: one frame subscription (switchable), actions out, config and
    health queryables. The subscription is swapped under a lock, between two frames."""

    def __init__(self, session, loaded: LoadedPolicy, input_key: str, action_key: str):
        self.session = session
        self.loaded = loaded
        self.actor = Actor(loaded)
        self.answered = 0
        self.failed = 0
        self.policy_us: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.hop_nodes: dict[str, int] = {}
        self._lock = threading.Lock()
        self._subscriber = LatestSubscriber.frames(session, input_key)
        self._policy = component("policy", loaded.type, loaded.path)
        self._config = session.declare_queryable(keys.CONFIG_VLA, self._on_config)
        self._health = HealthServer(session, NODE, NODE, self._report, now_unix_ns())
        self.actions = HopPublisher(session, action_key, NODE)

    @property
    def input_key(self) -> str:
        return self._subscriber.key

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
                if wanted != self._subscriber.key:
                    old = self._subscriber
                    self._subscriber = LatestSubscriber.frames(self.session, wanted)
                    old.undeclare()
                    log.info("now acting on %s", wanted)
            query.reply(keys.CONFIG_VLA, VlaConfig(input_key=self._subscriber.key).SerializeToString())

    def _report(self) -> NodeHealth:
        with self._lock:
            subscriber = self._subscriber
        return NodeHealth(
            inputs=[subscriber.key], outputs=[self.actions.key],
            messages=counters(subscriber.stats, out=self.answered, failed=self.failed),
            components=[self._policy], latency=[latency_summary("policy", list(self.policy_us))],
            settings={"episodes": str(self.actor.resets)},
        )

    def next_frame(self, timeout: float):
        with self._lock:
            subscriber = self._subscriber
        return subscriber.recv(timeout=timeout)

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
    p.add_argument("--action-key", default=keys.ACTION)
    p.add_argument("--camera-map", action="append", default=[], metavar="FEATURE=CAMERA",
                   help="feed a policy image feature from a frame camera (e.g. image=agentview)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--count", type=int, help="answer this many frames, then exit")
    p.add_argument("--idle-timeout-s", type=float, help="exit after this long without a frame")
    p.add_argument("--record", type=Path, help="append one JSON line per answered frame (hops, timings)")
    p.add_argument("--latency-out", type=Path, help="write the per-hop latency summary (JSON) here on exit")
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(log.name)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        loaded = load_policy(args.policy_path, device=args.device, camera_map=parse_camera_map(args.camera_map))
    except (PolicyLoadError, FeatureMappingError) as err:
        print(f"crt-vla: {err}", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(args.threads)
    latencies = HopLatencies(receiver=NODE)
    record = args.record.open("a") if args.record else None
    session = open_session_from_args(args)
    node = PolicyNode(session, loaded, args.input_key, args.action_key)
    print(f"crt-vla: {loaded.type} policy from {loaded.path} acting on {args.input_key} -> {args.action_key}",
          file=sys.stderr, flush=True)
    idle_since = time.monotonic()
    try:
        while args.count is None or node.answered < args.count:
            received = node.next_frame(timeout=0.2)
            if received is None:
                if args.idle_timeout_s is not None and time.monotonic() - idle_since > args.idle_timeout_s:
                    log.info("no frame for %.1f s; exiting", args.idle_timeout_s)
                    break
                continue
            idle_since = time.monotonic()
            policy_ms = node.answer(received)
            if policy_ms is None:
                continue
            frame = received.message
            latencies.add(frame.hops, received.recv_unix_ns)
            if record:
                record.write(json.dumps({"task": frame.task, "episode": frame.episode, "step": frame.step,
                                         "key": node.input_key, "hops": [hop.node for hop in frame.hops],
                                         "inference_ms": round(policy_ms, 3), "sent_unix_ns": now_unix_ns()})
                             + "\n")
                record.flush()
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
        session.close()
        if record:
            record.close()
        if args.latency_out:
            args.latency_out.write_text(json.dumps(latencies.summary(), indent=2) + "\n")
        ms = np.array(node.policy_us or [0.0]) / 1e3
        log.info("answered %d frames (%d failed, %d episodes); policy step p50 %.1f ms; hops seen %s",
                 node.answered, node.failed, node.actor.resets, float(np.median(ms)), node.hop_nodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
