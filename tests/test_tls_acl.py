"""The secured deployment (deploy/zenoh/tls-*.json5): mutual TLS and access control by node.

A router runs ``tls-router.json5`` and the nodes are its clients with their ``tls-<node>.json5``,
exactly as shipped except for the port and the certificate directory, which this test generates
with ``deploy/tls/make-certs.sh`` (no key is ever committed). Checked:

- the pipeline's nodes exchange frames over mutual TLS (the positive control);
- a peer with a certificate from another CA (even one naming a pipeline node), with no
  certificate, or over plain TCP never joins, so it can neither subscribe nor publish;
- a peer with a valid certificate whose CN is not a pipeline node can neither publish on nor
  receive from robot/** (access control, default deny);
- a monitor (CN=crt-monitor) receives robot/** but cannot publish on it;
- the router's rules grant exactly what the per-node table :data:`ROLES` implies (which CN may
  publish, subscribe to, serve and ask which key), nothing more;
- every cell of that table, for every CN and every pipeline key, on the running router: what is
  allowed works, what is not is refused by the router, each refusal next to a positive control on
  the same key.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, now_unix_ns
from crt_bridge.eval.graph import CORRUPT_NODE, CRT_NODE, POLICY_NODE
from crt_bridge.tools.probe import synthetic_frame

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy" / "zenoh"
MAKE_CERTS = REPO / "deploy" / "tls" / "make-certs.sh"
KEY = keys.CAM_RAW


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, Path]:
    """The pipeline's CA and certificates (plus a monitor, an operator and a stranger), and a rogue CA."""
    good = tmp_path_factory.mktemp("certs")
    rogue = tmp_path_factory.mktemp("rogue")
    run = lambda *args: subprocess.run([str(MAKE_CERTS), *map(str, args)], check=True, capture_output=True)  # noqa: E731
    run(good)  # the defaults: router and the four pipeline nodes
    run(good, "crt-monitor", "crt-operator", "stranger")
    run(rogue, "crt-node")  # the right name, the wrong CA
    return {"good": good, "rogue": rogue}


def set_json(config: zenoh.Config, key: str, value) -> None:
    config.insert_json5(key, json.dumps(value))


def router_config(port: int, certs: Path) -> zenoh.Config:
    config = zenoh.Config.from_file(str(DEPLOY / "tls-router.json5"))
    set_json(config, "listen/endpoints", [f"tls/127.0.0.1:{port}"])
    set_json(config, "transport/link/tls/root_ca_certificate", str(certs / "ca.pem"))
    set_json(config, "transport/link/tls/listen_certificate", str(certs / "router.pem"))
    set_json(config, "transport/link/tls/listen_private_key", str(certs / "router-key.pem"))
    return config


def client_config(
    port: int, certs: Path, name: str, file: str | None = None, certificate: bool = True, trust: Path | None = None
) -> zenoh.Config:
    """``deploy/zenoh/tls-<file>.json5`` pointed at this test's router, presenting
    ``certs/<name>.pem`` (or no certificate) and trusting ``trust/ca.pem`` (default ``certs``)."""
    config = zenoh.Config.from_file(str(DEPLOY / f"tls-{file or name}.json5"))
    set_json(config, "connect/endpoints", [f"tls/localhost:{port}"])
    set_json(config, "transport/link/tls/root_ca_certificate", str((trust or certs) / "ca.pem"))
    if certificate:
        set_json(config, "transport/link/tls/connect_certificate", str(certs / f"{name}.pem"))
        set_json(config, "transport/link/tls/connect_private_key", str(certs / f"{name}-key.pem"))
    else:
        set_json(config, "transport/link/tls/enable_mtls", False)
        set_json(config, "transport/link/tls/connect_certificate", None)
        set_json(config, "transport/link/tls/connect_private_key", None)
    return config


@pytest.fixture
def secured(port, certs):
    """A running router; ``join(name, ...)`` opens a client session, closed after the test."""
    sessions = [zenoh.open(router_config(port, certs["good"]))]

    def join(name: str, certs_dir: Path | None = None, **kwargs) -> zenoh.Session:
        session = zenoh.open(client_config(port, certs_dir or certs["good"], name, **kwargs))
        sessions.append(session)
        return session

    yield join
    for session in reversed(sessions):
        session.close()


def deliveries(
    sender: zenoh.Session, receiver: zenoh.Session, seconds: float, until_first: bool = False, key: str = KEY
) -> int:
    """Puts tagged payloads on ``key`` from ``sender`` every 50 ms for ``seconds`` and counts the
    ones ``receiver`` gets (tags keep a session's local loopback of its own puts out of it)."""
    tag = uuid.uuid4().bytes
    got: list[bytes] = []
    subscriber = receiver.declare_subscriber(key, lambda sample: got.append(sample.payload.to_bytes()))
    publisher = sender.declare_publisher(key)
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until_first and got):
            publisher.put(tag + b"payload")
            time.sleep(0.05)
        time.sleep(0.2)
        return sum(payload.startswith(tag) for payload in got)
    finally:
        publisher.undeclare()
        subscriber.undeclare()


def test_pipeline_nodes_exchange_frames_over_mutual_tls(secured):
    sim, vla = secured("sim-bridge"), secured("vla-node")
    frames = LatestSubscriber.frames(vla, KEY)
    publisher = HopPublisher(sim, KEY, "sim")
    assert publisher.wait_for_subscriber(10), "the TLS clients never met through the router"
    for step in range(3):
        publisher.publish(synthetic_frame(step, 16, 16, ["agentview", "wrist"]), now_unix_ns())
        received = frames.recv(timeout=10)
        assert received is not None and received.message.step == step
    assert deliveries(vla, sim, 5, until_first=True, key=keys.ACTION) > 0, "no action came back to sim-bridge"


@pytest.mark.parametrize(
    "who",
    ["a certificate from another CA", "no client certificate", "plain TCP"],
)
def test_a_peer_without_the_right_certificate_cannot_join(secured, certs, port, who):
    sim, vla = secured("sim-bridge"), secured("vla-node")
    # The outsider trusts the real CA (its certificate is public), so the router passes the
    # outsider's checks: only the router's own can keep it out.
    if who == "a certificate from another CA":
        config = client_config(port, certs["rogue"], "crt-node", trust=certs["good"])
    elif who == "no client certificate":
        config = client_config(port, certs["good"], "crt-node", certificate=False)
    else:
        config = zenoh.Config.from_json5(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
    # A client session whose link cannot be established fails to open: it never joins, so it
    # can neither subscribe nor publish. (Access control alone would also refuse it robot/**,
    # having no pipeline CN; this checks the TLS layer by itself.)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(config).close()
    assert deliveries(sim, vla, 10, until_first=True) > 0, "the pipeline itself stopped working"


def test_a_certified_stranger_can_neither_publish_nor_subscribe_on_robot(secured):
    sim, vla = secured("sim-bridge"), secured("vla-node")
    stranger = secured("stranger", file="crt-node")  # a pipeline node's config, another CN
    assert deliveries(sim, vla, 10, until_first=True) > 0, "positive control failed"
    assert deliveries(stranger, vla, 1.5) == 0, "a stranger published on robot/**"
    assert deliveries(sim, stranger, 1.5) == 0, "a stranger subscribed to robot/**"


def test_a_monitor_may_watch_robot_but_not_publish(secured):
    sim, vla = secured("sim-bridge"), secured("vla-node")
    monitor = secured("crt-monitor")
    assert deliveries(sim, monitor, 10, until_first=True) > 0, "the monitor cannot watch"
    assert deliveries(monitor, vla, 1.5) == 0, "the monitor published on robot/**"


# The per-node table: what each CN may do, on which keys (key expressions, as the router's rules
# take them). The keys are the ones the nodes use in code (crt_bridge.bus.keys, twin of
# services/bus/src/keys.rs; each health key from the node's name as crt-eval asks for it).
# deploy/zenoh/tls-router.json5 is this table in zenoh's terms: the first test below checks that it
# grants exactly what the table implies, and the ones after it check every cell against the running
# router, for every CN and every pipeline key, allowed and refused.


@dataclass(frozen=True)
class Role:
    publishes: tuple[str, ...] = ()  # puts on these keys
    subscribes: tuple[str, ...] = ()  # receives the puts on these keys
    serves: tuple[str, ...] = ()  # declares a queryable on these keys and replies
    asks: tuple[str, ...] = ()  # queries these keys and receives the replies


ROBOT_ALL = "robot/**"
FRAMES = (keys.CAM_RAW, keys.CAM_CORRUPTED, keys.CAM_RESTORED)
DATA_KEYS = (*FRAMES, keys.ACTION)
CONFIG_KEYS = (keys.CONFIG_CORRUPT, keys.CONFIG_VLA)
HEALTH_KEYS = tuple(keys.health(node) for node in (CORRUPT_NODE, CRT_NODE, POLICY_NODE))
SERVICE_KEYS = CONFIG_KEYS + HEALTH_KEYS
PIPELINE_KEYS = DATA_KEYS + SERVICE_KEYS

ROLES = {
    "sim-bridge": Role(publishes=(keys.CAM_RAW,), subscribes=(keys.ACTION,)),
    "corrupt-node": Role(
        publishes=(keys.CAM_CORRUPTED,),
        subscribes=(keys.CAM_RAW,),
        serves=(keys.CONFIG_CORRUPT, keys.health(CORRUPT_NODE)),  # its spec (the control channel), health
    ),
    "crt-node": Role(publishes=(keys.CAM_RESTORED,), subscribes=(keys.CAM_CORRUPTED,), serves=(keys.health(CRT_NODE),)),
    # All three frame keys: crt-vla's input is switched at run time (robot/config/vla), and on
    # robot/cam/restored it falls back to corrupted frames when restored ones are late.
    "vla-node": Role(publishes=(keys.ACTION,), subscribes=FRAMES, serves=(keys.CONFIG_VLA, keys.health(POLICY_NODE))),
    # Watches everything and asks for health; never a config query, which can set a config.
    "crt-monitor": Role(subscribes=(ROBOT_ALL,), asks=(keys.HEALTH_ALL,)),
    "crt-operator": Role(asks=(*CONFIG_KEYS, keys.HEALTH_ALL)),
}


def may(cn: str, duty: str, key: str) -> bool:
    """Whether ``cn`` has ``duty`` ("publishes", "subscribes", "serves", "asks") on ``key``."""
    return any(zenoh.KeyExpr(allowed).includes(key) for allowed in getattr(ROLES[cn], duty))


def the(duty: str, key: str) -> str | None:
    """The first CN of :data:`ROLES` with ``duty`` on ``key``: the legitimate counterpart of a
    test; None where no CN has that duty."""
    return next((cn for cn in ROLES if may(cn, duty, key)), None)


def cells(keys_: tuple[str, ...]) -> list:
    return [pytest.param(cn, key, id=f"{cn}:{key}") for cn in ROLES for key in keys_]


def implied_grants(role: Role) -> set[tuple[str, str, str]]:
    """The (message, flow, key expression) allowances the router needs for ``role``; ingress is
    what the router takes from the CN, egress what it sends it (see tls-router.json5)."""
    # Every CN is told of every subscription, so that a client sends what it must not send and
    # the router refuses it, and a publisher sees a subscription on robot/**.
    grants = {("declare_subscriber", "egress", ROBOT_ALL)}
    grants |= {("put", "ingress", key) for key in role.publishes}
    for key in role.subscribes:
        grants |= {("declare_subscriber", "ingress", key), ("put", "egress", key)}
    for key in role.serves:
        # A query keeps its own key on the way: crt-health's robot/health/** must reach each node.
        asked = keys.HEALTH_ALL if zenoh.KeyExpr(keys.HEALTH_ALL).includes(key) else key
        grants |= {("declare_queryable", "ingress", key), ("reply", "ingress", key), ("query", "egress", asked)}
    for key in role.asks:
        grants |= {("query", "ingress", key), ("reply", "egress", key)}
    return grants


def test_the_router_grants_exactly_the_table():
    acl = json.loads(zenoh.Config.from_file(str(DEPLOY / "tls-router.json5")).get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert all(rule["permission"] == "allow" for rule in rules.values()), "a deny rule: say why, and test it"
    subjects = {}
    for subject in acl["subjects"]:
        others = {name: value for name, value in subject.items() if name not in ("id", "cert_common_names")}
        assert not any(others.values()), f"subject {subject['id']} matches on more than the CN: {others}"
        subjects[subject["id"]] = subject["cert_common_names"]
    granted: dict[str, set[tuple[str, str, str]]] = {}
    for policy in acl["policies"]:
        allows = {
            (message, flow, key)
            for rule in map(rules.__getitem__, policy["rules"])
            for message in rule["messages"]
            for flow in rule["flows"]
            for key in rule["key_exprs"]
        }
        for cn in (cn for subject in policy["subjects"] for cn in subjects[subject]):
            granted.setdefault(cn, set()).update(allows)
    assert granted.keys() == ROLES.keys()
    for cn, role in ROLES.items():
        implied = implied_grants(role)
        assert granted[cn] == implied, f"{cn}: extra {granted[cn] - implied}, missing {implied - granted[cn]}"


# Short windows: every refusal below is checked only after a positive control on the same key got
# through, so the router has seen every declaration involved; these bound how late a message that
# was wrongly let through could still come. (A query the router refuses ends at once: it answers
# the asker's query with its final, empty response rather than leaving it to time out.)
SETTLE_S = 0.2
ASK_WINDOW_S = 0.5
PATIENCE_S = 10.0


class Bus:
    """One secured router for the module and two client sessions per CN: ``actor(cn)`` is the
    one under test, ``peer(cn)`` plays the legitimate counterpart (a separate session, so a
    session's local delivery of its own puts and queries never stands in for the router's)."""

    def __init__(self, certs: Path):
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        self.certs = certs
        self.sessions: dict[tuple[str, str], zenoh.Session] = {}
        self.router = zenoh.open(router_config(self.port, certs))

    def _session(self, cn: str, part: str) -> zenoh.Session:
        if (cn, part) not in self.sessions:
            assert (DEPLOY / f"tls-{cn}.json5").is_file(), f"deploy/zenoh/tls-{cn}.json5 is missing"
            self.sessions[cn, part] = zenoh.open(client_config(self.port, self.certs, cn))
        return self.sessions[cn, part]

    def actor(self, cn: str) -> zenoh.Session:
        return self._session(cn, "actor")

    def peer(self, cn: str) -> zenoh.Session:
        return self._session(cn, "peer")

    def close(self) -> None:
        for session in self.sessions.values():
            session.close()
        self.router.close()


@pytest.fixture(scope="module")
def bus(certs):
    bus = Bus(certs["good"])
    yield bus
    bus.close()


def wait(condition: Callable[[], bool], seconds: float = PATIENCE_S) -> bool:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


class Inbox:
    """A subscriber on ``key`` that keeps every payload."""

    def __init__(self, session: zenoh.Session, key: str):
        self.got: list[bytes] = []
        self._subscriber = session.declare_subscriber(key, lambda sample: self.got.append(sample.payload.to_bytes()))

    def count(self, tag: bytes) -> int:
        return sum(payload == tag for payload in self.got)

    def close(self) -> None:
        self._subscriber.undeclare()


def put_until(session: zenoh.Session, key: str, inbox: Inbox, enough: int = 1) -> int:
    """Puts one tag on ``key`` every 20 ms until ``inbox`` has it ``enough`` times (or the
    patience runs out); how many times it has it."""
    tag = uuid.uuid4().bytes
    publisher = session.declare_publisher(key)
    try:
        wait(lambda: publisher.put(tag) or time.sleep(0.02) or inbox.count(tag) >= enough)
        return inbox.count(tag)
    finally:
        publisher.undeclare()


class Server:
    """A queryable on ``key`` answering every query with its own tag (or refusing it with it)."""

    def __init__(self, session: zenoh.Session, key: str, refuse: bool = False):
        self.tag = uuid.uuid4().bytes

        def answer(query: zenoh.Query) -> None:
            if refuse:
                query.reply_err(self.tag)
            else:
                query.reply(key, self.tag)

        self._queryable = session.declare_queryable(key, answer)

    def close(self) -> None:
        self._queryable.undeclare()


def answers(session: zenoh.Session, key: str, timeout: float = ASK_WINDOW_S) -> list[bytes]:
    """The payloads of every reply (or error) to one query on ``key``."""
    return [(reply.ok or reply.err).payload.to_bytes() for reply in session.get(key, timeout=timeout)]


def ask_until(session: zenoh.Session, key: str, wanted: set[bytes]) -> list[bytes]:
    """Asks ``key`` again and again until every tag in ``wanted`` came back (a queryable's
    declaration takes a moment to reach the router) or the patience runs out; every reply."""
    got: list[bytes] = []
    deadline = time.monotonic() + PATIENCE_S
    while not wanted <= set(got) and time.monotonic() < deadline:
        got += answers(session, key)
    return got


@pytest.mark.parametrize(("cn", "key"), cells(PIPELINE_KEYS))
def test_each_node_publishes_only_its_outputs(bus, cn, key):
    allowed = may(cn, "publishes", key)
    receiver = the("subscribes", key)
    inbox = Inbox(bus.peer(receiver), key)
    publisher = bus.actor(cn).declare_publisher(key)
    tag = uuid.uuid4().bytes
    try:
        # A client sends a put only where it knows of a subscriber: without this, a refusal below
        # would be the client's own doing, not the router's.
        assert wait(lambda: publisher.matching_status.matching), f"{cn} never learnt of {receiver} on {key}"
        for _ in range(5):
            publisher.put(tag)
            time.sleep(0.02)
        if allowed:
            assert wait(lambda: inbox.count(tag) > 0), f"{cn} cannot publish its own {key}"
            return
        if the("publishes", key) is not None:  # the positive control: the key's publisher meanwhile
            assert put_until(bus.peer(the("publishes", key)), key, inbox) > 0, f"{receiver} hears nothing on {key}"
        time.sleep(SETTLE_S)
        assert inbox.count(tag) == 0, f"{cn} published on {key}"
    finally:
        publisher.undeclare()
        inbox.close()


@pytest.mark.parametrize(("cn", "key"), cells(DATA_KEYS))
def test_each_node_subscribes_only_to_its_inputs(bus, cn, key):
    # Only the data keys carry puts; the service keys carry queries (the next two tests).
    allowed = may(cn, "subscribes", key)
    watched = Inbox(bus.actor(cn), key)
    reference = Inbox(bus.peer(the("subscribes", key)), key)  # the positive control
    try:
        # A few puts past the reference's first, so that the watched subscriber, declared first,
        # had every chance to be served too.
        assert put_until(bus.peer(the("publishes", key)), key, reference, enough=3) >= 3, "the positive control failed"
        time.sleep(SETTLE_S)
        if allowed:
            assert watched.got, f"{cn} cannot subscribe to its input {key}"
        else:
            assert not watched.got, f"{cn} received {key}"
    finally:
        reference.close()
        watched.close()


@pytest.mark.parametrize(("cn", "key"), cells(SERVICE_KEYS))
def test_each_node_asks_only_what_it_may(bus, cn, key):
    allowed = may(cn, "asks", key)
    server = Server(bus.peer(the("serves", key)), key)
    try:
        assert server.tag in ask_until(bus.peer(the("asks", key)), key, {server.tag}), "the positive control failed"
        if allowed:
            assert server.tag in ask_until(bus.actor(cn), key, {server.tag}), f"{cn} cannot ask {key}"
        else:
            assert answers(bus.actor(cn), key) == [], f"{cn} was answered on {key}"
    finally:
        server.close()


@pytest.mark.parametrize(("cn", "key"), cells(SERVICE_KEYS))
def test_each_node_serves_only_its_own_keys(bus, cn, key):
    allowed = may(cn, "serves", key)
    impostor = Server(bus.actor(cn), key)
    server = Server(bus.peer(the("serves", key)), key)  # the positive control
    asker = bus.peer(the("asks", key))
    try:
        got = ask_until(asker, key, {server.tag, impostor.tag} if allowed else {server.tag})
        assert server.tag in got, f"the positive control failed: {the('serves', key)} was not heard on {key}"
        if allowed:
            assert impostor.tag in got, f"{cn} cannot serve its own {key}"
        else:
            got += answers(asker, key)  # once more, now that the router has seen every declaration
            assert impostor.tag not in got, f"{cn} answered on {key}"
    finally:
        server.close()
        impostor.close()


def test_a_health_query_on_every_node_reaches_each_of_them(bus):
    # crt-health asks robot/health/**, and a query keeps that key on its way to each node: each
    # node's rule must let queries on robot/health/** through to it, not only ones on its own key.
    servers = [Server(bus.peer(the("serves", key)), key) for key in HEALTH_KEYS]
    try:
        tags = {server.tag for server in servers}
        assert tags <= set(ask_until(bus.actor("crt-monitor"), keys.HEALTH_ALL, tags))
    finally:
        for server in servers:
            server.close()


def test_the_operator_hears_a_refused_config(bus):
    # corrupt-node and crt-vla refuse a bad config with an error reply, sent on the query's key.
    for key in CONFIG_KEYS:
        server = Server(bus.peer(the("serves", key)), key, refuse=True)
        try:
            assert server.tag in ask_until(bus.actor("crt-operator"), key, {server.tag}), f"no refusal on {key}"
        finally:
            server.close()


def test_a_monitor_on_robot_wildcard_sees_every_data_key(bus):
    # No rule on a single key includes a subscription on robot/**, so a publisher learns of it
    # only through the router's see-subscriptions rule (robot/**); without it, it would not send.
    inbox = Inbox(bus.actor("crt-monitor"), "robot/**")
    try:
        for key in DATA_KEYS:
            assert put_until(bus.peer(the("publishes", key)), key, inbox) > 0, f"the monitor missed {key}"
    finally:
        inbox.close()
