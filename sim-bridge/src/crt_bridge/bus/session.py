"""How a node opens its Zenoh session; mirrors ``crt_bus::config``.

:func:`loopback_config` / :func:`open_session`: the embedded loopback peer of
``deploy/zenoh/loopback-{rendezvous,joiner}.json5`` (a test keeps them equal), or a deployment's
config file, with the same ``--zenoh-*`` options and ``CRT_ZENOH_*`` variables as the Rust nodes.
"""

from __future__ import annotations

import json
import logging
import os
import socket
from collections.abc import Sequence

import zenoh

from crt_bridge.bus.validate import DEFAULT_LIMITS

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
# The transport drops a message larger than this on receipt, before reassembling it (zenoh's
# default is 1 GiB); the same as the decode limit, DEFAULT_LIMITS.max_payload_bytes.
MAX_MESSAGE_SIZE = DEFAULT_LIMITS.max_payload_bytes


RENDEZVOUS = "rendezvous"
JOINER = "joiner"


# Where a Zenoh config turns shared memory on or off (crt_bus::config::SHM_ENABLED).
SHM_ENABLED = "transport/shared_memory/enabled"


def loopback_config(port: int = DEFAULT_PORT, role: str = JOINER) -> zenoh.Config:
    """The embedded loopback peer (``deploy/zenoh/loopback-{rendezvous,joiner}.json5``).

    The rendezvous holder listens on ``port`` and an ephemeral port and connects to nobody; a
    joiner listens on an ephemeral port and connects to ``port``. Gossip over open links meshes
    them; multicast is off. A listener that cannot bind fails ``open``, which is how a node learns
    that it lost the race for the rendezvous.
    """
    rendezvous = f"tcp/127.0.0.1:{port}"
    if role == RENDEZVOUS:
        listen, connect = [rendezvous, "tcp/127.0.0.1:0"], []
    elif role == JOINER:
        listen, connect = ["tcp/127.0.0.1:0"], [rendezvous]
    else:
        raise ValueError(f"unknown loopback role {role!r}: expected {RENDEZVOUS!r} or {JOINER!r}")
    return zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": listen, "exit_on_failure": True},
                "connect": {
                    "endpoints": connect,
                    "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5},
                },
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
                # The transport's frame-size cap, equal to the decode limit (see MAX_MESSAGE_SIZE);
                # shared memory with the other nodes of this host (off: shm="off").
                "transport": {
                    "link": {"rx": {"max_message_size": MAX_MESSAGE_SIZE}},
                    "shared_memory": {"enabled": True},
                },
            }
        )
    )


def session_config(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    role: str = JOINER,
    shm: str | None = None,
) -> zenoh.Config:
    """The same precedence as the Rust ``BusArgs``: a config file replaces the loopback default;
    explicit endpoints replace the config's; ``shm`` ("on"/"off") overrides the config's shared
    memory. Unset arguments fall back to the ``CRT_ZENOH_*`` environment variables the Rust nodes
    read. ``role`` picks the loopback form."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
    shm = _shm_switch(shm)
    if zenoh_config:
        try:
            config = zenoh.Config.from_file(zenoh_config)
        except Exception as err:  # zenoh raises its own ZError with the parse message
            raise ValueError(f"cannot load Zenoh config {zenoh_config}: {err}") from err
    else:
        config = loopback_config(port, role)
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if shm is not None:
        config.insert_json5(SHM_ENABLED, json.dumps(shm == "on"))
    return config


def shm_enabled(config: zenoh.Config) -> bool:
    """Whether a session opened with ``config`` offers shared memory to its peers."""
    try:
        return json.loads(config.get_json(SHM_ENABLED)) is True
    except zenoh.ZError:  # a wheel built without shared memory has no such key
        return False


def open_session(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    shm: str | None = None,
) -> zenoh.Session:
    """Opens a session; arguments as :func:`session_config`. On the loopback default, takes the
    rendezvous port when it is free and joins otherwise (also when another node wins a race)."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
    if zenoh_config or listen or connect:
        return zenoh.open(session_config(zenoh_config, port, listen, connect, shm=shm))
    if _port_is_free(port):
        try:
            return zenoh.open(session_config(port=port, role=RENDEZVOUS, shm=shm))
        except zenoh.ZError as err:
            log.debug("rendezvous %d taken meanwhile, joining: %s", port, err)
    return zenoh.open(session_config(port=port, role=JOINER, shm=shm))


def frame_pool(zenoh_config: str | None = None, shm: str | None = None, pool_mb: int | None = None):
    """The shared-memory pool a node that publishes frames copies them into, when the session
    these options describe has shared memory on (``None`` when off). Logged, as in Rust."""
    from crt_bridge.bus.shm import DEFAULT_POOL_BYTES, ShmPool

    if not shm_enabled(session_config(zenoh_config, shm=shm)):
        log.info("shared memory off: frames go over the network path")
        return None
    pool_mb = pool_mb or (int(os.environ["CRT_ZENOH_SHM_POOL_MB"]) if os.environ.get("CRT_ZENOH_SHM_POOL_MB") else None)
    pool_bytes = pool_mb << 20 if pool_mb else DEFAULT_POOL_BYTES
    try:
        pool = ShmPool(pool_bytes)
    except (ImportError, zenoh.ZError) as err:  # a wheel without SHM, or a /dev/shm too small
        log.warning("no %d MiB shared-memory pool (%s); frames go over the network path", pool_bytes >> 20, err)
        return None
    log.info("shared memory on: frames copied into a %d MiB pool for receivers on this host", pool.pool_bytes >> 20)
    return pool


def frame_pool_from_args(args):
    return frame_pool(args.zenoh_config, args.shm, args.shm_pool_mb)


def _with_environment(zenoh_config, port, listen, connect):
    zenoh_config = zenoh_config or os.environ.get("CRT_ZENOH_CONFIG")
    if port is None:
        port = int(os.environ["CRT_ZENOH_PORT"]) if os.environ.get("CRT_ZENOH_PORT") else DEFAULT_PORT
    listen = list(listen) or _env_list("CRT_ZENOH_LISTEN")
    connect = list(connect) or _env_list("CRT_ZENOH_CONNECT")
    return zenoh_config, port, listen, connect


def _shm_switch(shm: str | None) -> str | None:
    shm = shm or os.environ.get("CRT_ZENOH_SHM") or None
    if shm not in (None, "on", "off"):
        raise ValueError(f"shared memory must be 'on' or 'off', got {shm!r}")
    return shm


def _port_is_free(port: int) -> bool:
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def add_bus_arguments(parser) -> None:
    """The bus options every Python node's CLI shares (same names as the Rust nodes')."""
    parser.add_argument("--zenoh-config", help="Zenoh json5 config replacing the loopback default")
    parser.add_argument("--zenoh-port", type=int, help=f"loopback rendezvous port (default {DEFAULT_PORT})")
    parser.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    parser.add_argument("--connect", action="append", default=[], help="endpoint to connect to (repeatable)")
    parser.add_argument("--shm", choices=("on", "off"),
                        help="shared memory with this host's nodes (default: the config's; on in the loopback default)")
    parser.add_argument("--shm-pool-mb", type=int, help="a frame publisher's shared-memory pool in MiB (default 32)")


def open_session_from_args(args) -> zenoh.Session:
    return open_session(zenoh_config=args.zenoh_config, port=args.zenoh_port, listen=args.listen, connect=args.connect,
                        shm=args.shm)


def _env_list(name: str) -> list[str]:
    return [item for item in os.environ.get(name, "").split(",") if item]
