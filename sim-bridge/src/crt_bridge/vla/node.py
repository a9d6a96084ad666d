"""``crt-vla``: a LeRobot policy acting on the frames it receives over Zenoh.

    crt-vla --policy.path sim-bridge/checkpoints/metaworld-pixel --input-key robot/cam/restored
    HF_HUB_OFFLINE=0 crt-vla --policy.path lerobot/smolvla_base ...      # a hub id, where there is a hub

Per frame: the frame's cameras and state go onto the policy's input features
(:mod:`crt_bridge.vla.features`), through the policy's own pre-processor, ``select_action``, its
post-processor, and out as the ``crt.v1.Action`` of that (episode, step), carrying the frame's hops
plus this node's. The policy (and its processors) are reset at every episode's first frame.

The frame key can be switched at run time by a query on ``robot/config/vla`` with a JSON payload
``{"input_key": "robot/cam/corrupted"}`` (an empty query reports the key in force), so an evaluation
moves between clean / corrupted / restored without reloading the policy.

Loading (:func:`load_policy`): a local directory saved by LeRobot (``config.json``,
``model.safetensors``, ``policy_preprocessor.json``, ``policy_postprocessor.json``) or a hub id
(SmolVLA ``lerobot/smolvla_base``, pi0.5 ``lerobot/pi05_base`` or their fine-tunes), which
``huggingface_hub`` resolves from its cache when ``HF_HUB_OFFLINE=1`` (set by default here) and
downloads otherwise. The policy classes come from LeRobot's own factory
(``get_policy_class(config.type)``); ``crt_pixel`` (ours) registers itself on import. SmolVLA and
pi0.5 additionally need ``pip install 'lerobot[smolvla]'`` / ``'lerobot[pi]'`` (transformers) and
their weights, neither of which exists on this offline machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crt_bridge import keys
from crt_bridge.bus import (
    HopPublisher,
    LatestSubscriber,
    action_for,
    add_bus_arguments,
    now_unix_ns,
    open_session_from_args,
)
from crt_bridge.frames import frame_images
from crt_bridge.latency import HopLatencies
from crt_bridge.logs import setup_logging
from crt_bridge.vla.features import STATE_KEY, FeatureMap, FeatureMappingError, parse_camera_map

log = logging.getLogger("crt-vla")

NODE = "crt-vla"
CONFIG_KEY = "robot/config/vla"
INPUT_KEYS = (keys.CAM_RAW, keys.CAM_CORRUPTED, keys.CAM_RESTORED)
CHECKPOINT_FILES = ("config.json", "model.safetensors")


class PolicyLoadError(RuntimeError):
    """The checkpoint cannot be loaded; the message says what to do."""


def resolve_checkpoint(path_or_id: str) -> str:
    """A local checkpoint directory, or a hub id resolved (from the cache when offline) to one."""
    path = Path(path_or_id).expanduser()
    looks_local = path.exists() or path_or_id.startswith((".", "/", "~")) or path_or_id.count("/") != 1
    if looks_local:
        if not path.is_dir():
            raise PolicyLoadError(f"no checkpoint directory at {path_or_id!r} (a LeRobot policy folder or a hub id "
                                  "such as lerobot/smolvla_base)")
        missing = [name for name in CHECKPOINT_FILES if not (path / name).is_file()]
        if missing:
            raise PolicyLoadError(f"{path} is not a LeRobot checkpoint: {', '.join(missing)} missing "
                                  "(save it with policy.save_pretrained and its processors' save_pretrained)")
        return str(path)
    try:
        from huggingface_hub import snapshot_download
    except ImportError as err:  # pragma: no cover - comes with lerobot
        raise PolicyLoadError("huggingface_hub is not installed: pip install 'crt-bridge[vla]'") from err
    offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False")
    try:
        return snapshot_download(path_or_id, local_files_only=offline)
    except Exception as err:  # noqa: BLE001 - huggingface_hub raises several kinds
        hint = ("HF_HUB_OFFLINE=1 and it is not in the local hub cache: download it where there is a hub "
                f"(huggingface-cli download {path_or_id}) or pass a local directory") if offline else str(err)
        raise PolicyLoadError(f"cannot resolve hub id {path_or_id!r}: {hint}") from err


@dataclass
class LoadedPolicy:
    policy: object
    preprocessor: object
    postprocessor: object
    feature_map: FeatureMap
    type: str
    path: str


def load_policy(path_or_id: str, *, device: str = "cpu", camera_map: dict[str, str] | None = None) -> LoadedPolicy:
    """Loads a LeRobot policy and its own processors from a checkpoint directory or hub id."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    path = resolve_checkpoint(path_or_id)
    try:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.configs.types import FeatureType
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        import crt_bridge.vla.pixel_policy  # noqa: F401 - registers "crt_pixel"
    except ImportError as err:
        raise PolicyLoadError(f"LeRobot is not installed ({err}): run scripts/setup.sh (it installs sim-bridge[vla])") \
            from err
    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    if config.type == "crt_pixel":
        from crt_bridge.vla.pixel_policy import CrtPixelPolicy as policy_class
    else:
        try:
            policy_class = get_policy_class(config.type)
        except (ImportError, ValueError) as err:
            raise PolicyLoadError(f"policy type {config.type!r} cannot be built here: {err}") from err
    policy = policy_class.from_pretrained(path, config=config)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    images = {key: tuple(ft.shape) for key, ft in config.input_features.items() if ft.type is FeatureType.VISUAL}
    state = config.input_features.get(STATE_KEY)
    feature_map = FeatureMap(images, state.shape[0] if state is not None else None, camera_map)
    return LoadedPolicy(policy, preprocessor, postprocessor, feature_map, config.type, path)


@dataclass
class Actor:
    """One frame in, one action vector out, through the policy's own processors."""

    loaded: LoadedPolicy
    episode_key: tuple | None = None
    resets: int = 0

    def act(self, frame) -> np.ndarray:
        import torch

        key = (frame.task, frame.episode)
        if frame.step == 0 or key != self.episode_key:
            self.loaded.policy.reset()
            for pipeline in (self.loaded.preprocessor, self.loaded.postprocessor):
                pipeline.reset()
            self.episode_key = key
            self.resets += 1
        observation = self.loaded.feature_map.observation(frame.task, frame_images(frame), list(frame.state),
                                                          frame.instruction)
        observation = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in observation.items()}
        with torch.inference_mode():
            batch = self.loaded.preprocessor(observation)
            action = self.loaded.policy.select_action(batch)
            action = self.loaded.postprocessor(action)
        return np.asarray(action, dtype=np.float32).reshape(-1)


@dataclass
class NodeStats:
    answered: int = 0
    failed: int = 0
    inference_ms: list[float] = field(default_factory=list)
    hop_nodes: dict[str, int] = field(default_factory=dict)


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
    actor = Actor(loaded)
    stats = NodeStats()
    latencies = HopLatencies(receiver="crt-vla")
    record = args.record.open("a") if args.record else None
    session = open_session_from_args(args)
    lock = threading.Lock()
    state = {"key": args.input_key}
    subscriber = {"sub": LatestSubscriber.frames(session, args.input_key)}

    def on_query(query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        with lock:
            if payload:
                try:
                    wanted = json.loads(payload)["input_key"]
                    if wanted not in INPUT_KEYS:
                        raise ValueError(f"input_key must be one of {INPUT_KEYS}")
                except (ValueError, KeyError, TypeError) as err:
                    query.reply_err(f"bad config {payload[:200]!r}: {err}")
                    return
                if wanted != state["key"]:
                    old = subscriber["sub"]
                    subscriber["sub"] = LatestSubscriber.frames(session, wanted)
                    old.undeclare()
                    state["key"] = wanted
                    log.info("now acting on %s", wanted)
            query.reply(CONFIG_KEY, json.dumps({"input_key": state["key"], "policy": loaded.path,
                                                "type": loaded.type, "answered": stats.answered}))

    queryable = session.declare_queryable(CONFIG_KEY, on_query)
    actions = HopPublisher(session, args.action_key, NODE)
    print(f"crt-vla: {loaded.type} policy from {loaded.path} acting on {args.input_key} -> {args.action_key}",
          file=sys.stderr, flush=True)
    idle_since = time.monotonic()
    try:
        while args.count is None or stats.answered < args.count:
            with lock:
                sub = subscriber["sub"]
            received = sub.recv(timeout=0.2)
            if received is None:
                if args.idle_timeout_s is not None and time.monotonic() - idle_since > args.idle_timeout_s:
                    log.info("no frame for %.1f s; exiting", args.idle_timeout_s)
                    break
                continue
            idle_since = time.monotonic()
            frame = received.message
            started = time.perf_counter()
            try:
                vector = actor.act(frame)
            except FeatureMappingError as err:
                stats.failed += 1
                log.warning("episode %d step %d: %s", frame.episode, frame.step, err)
                continue
            inference_ms = 1e3 * (time.perf_counter() - started)
            actions.publish(action_for(frame, vector.tolist()), received.recv_unix_ns)
            latencies.add(frame.hops, received.recv_unix_ns)
            stats.answered += 1
            stats.inference_ms.append(inference_ms)
            for hop in frame.hops:
                stats.hop_nodes[hop.node] = stats.hop_nodes.get(hop.node, 0) + 1
            if record:
                record.write(json.dumps({"task": frame.task, "episode": frame.episode, "step": frame.step,
                                         "key": sub.key, "hops": [hop.node for hop in frame.hops],
                                         "inference_ms": round(inference_ms, 3), "sent_unix_ns": now_unix_ns()})
                             + "\n")
                record.flush()
    except KeyboardInterrupt:
        pass
    finally:
        queryable.undeclare()
        session.close()
        if record:
            record.close()
        if args.latency_out:
            args.latency_out.write_text(json.dumps(latencies.summary(), indent=2) + "\n")
        ms = np.array(stats.inference_ms or [0.0])
        log.info("answered %d frames (%d failed, %d episodes); policy step p50 %.1f ms; hops seen %s",
                 stats.answered, stats.failed, actor.resets, float(np.median(ms)), stats.hop_nodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
