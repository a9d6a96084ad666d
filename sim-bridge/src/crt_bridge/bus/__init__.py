"""The bus from Python: the twin of the Rust ``crt-bus`` crate, module for module.

- :mod:`~crt_bridge.bus.wire`: the ``crt.v1`` types generated from ``protos/crt/v1/messages.proto``;
- :mod:`~crt_bridge.bus.keys`: the key expressions (``keys.rs``);
- :mod:`~crt_bridge.bus.session`: the embedded loopback session or a deployment's (``config.rs``);
- :mod:`~crt_bridge.bus.validate`: decoding with limits, refusals as counted rejections;
- :mod:`~crt_bridge.bus.subscriber`: the latest-only subscriber;
- :mod:`~crt_bridge.bus.publisher`: the hop-stamping publisher;
- :mod:`~crt_bridge.bus.query`: a query retried until a queryable answers;
- :mod:`~crt_bridge.bus.frames`: numpy images to and from wire frames;
- :mod:`~crt_bridge.bus.hops`: per-hop latency from the hop stamps a message carries.

What a node needs is re-exported here: ``from crt_bridge.bus import HopPublisher, open_session``.
"""

from crt_bridge.bus.clock import now_unix_ns
from crt_bridge.bus.publisher import HopPublisher, action_for
from crt_bridge.bus.query import Refused, Unanswered, ask
from crt_bridge.bus.session import (
    DEFAULT_PORT,
    JOINER,
    MAX_MESSAGE_SIZE,
    RENDEZVOUS,
    add_bus_arguments,
    loopback_config,
    open_session,
    open_session_from_args,
    session_config,
)
from crt_bridge.bus.subscriber import LatestSubscriber, Received, SubscriberStats

__all__ = [
    "DEFAULT_PORT",
    "JOINER",
    "MAX_MESSAGE_SIZE",
    "RENDEZVOUS",
    "HopPublisher",
    "LatestSubscriber",
    "Received",
    "Refused",
    "SubscriberStats",
    "Unanswered",
    "action_for",
    "add_bus_arguments",
    "ask",
    "loopback_config",
    "now_unix_ns",
    "open_session",
    "open_session_from_args",
    "session_config",
]
