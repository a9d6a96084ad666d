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
                # The transport's frame-size cap, equal to the decode limit (see MAX_MESSAGE_SIZE).
                "transport": {"link": {"rx": {"max_message_size": MAX_MESSAGE_SIZE}}},
            }
        )
    )


def session_config(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    role: str = JOINER,
) -> zenoh.Config:
    """The same precedence as the Rust ``BusArgs``: a config file replaces the loopback default;
    explicit endpoints replace the config's. Unset arguments fall back to the ``CRT_ZENOH_*``
    environment variables the Rust nodes read. ``role`` picks the loopback form."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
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
    return config


def open_session(
    zenoh_config: str | None = None,
    port: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
) -> zenoh.Session:
    """Opens a session; arguments as :func:`session_config`. On the loopback default, takes the
    rendezvous port when it is free and joins otherwise (also when another node wins a race)."""
    zenoh_config, port, listen, connect = _with_environment(zenoh_config, port, listen, connect)
    if zenoh_config or listen or connect:
        return zenoh.open(session_config(zenoh_config, port, listen, connect))
    if _port_is_free(port):
        try:
            return zenoh.open(loopback_config(port, RENDEZVOUS))
        except zenoh.ZError as err:
            log.debug("rendezvous %d taken meanwhile, joining: %s", port, err)
    return zenoh.open(loopback_config(port, JOINER))


def _with_environment(zenoh_config, port, listen, connect):
    zenoh_config = zenoh_config or os.environ.get("CRT_ZENOH_CONFIG")
    if port is None:
        port = int(os.environ["CRT_ZENOH_PORT"]) if os.environ.get("CRT_ZENOH_PORT") else DEFAULT_PORT
    listen = list(listen) or _env_list("CRT_ZENOH_LISTEN")
    connect = list(connect) or _env_list("CRT_ZENOH_CONNECT")
    return zenoh_config, port, listen, connect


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


def open_session_from_args(args) -> zenoh.Session:
    return open_session(zenoh_config=args.zenoh_config, port=args.zenoh_port, listen=args.listen, connect=args.connect)


def _env_list(name: str) -> list[str]:
    return [item for item in os.environ.get(name, "").split(",") if item]
