"""The secured deployment (deploy/zenoh/tls-*.json5): mutual TLS and access control on robot/**.

A router runs ``tls-router.json5`` and the nodes are its clients with their ``tls-<node>.json5``,
exactly as shipped except for the port and the certificate directory, which this test generates
with ``deploy/tls/make-certs.sh`` (no key is ever committed). Checked:

- the pipeline's nodes exchange frames over mutual TLS (the positive control);
- a peer with a certificate from another CA (even one naming a pipeline node), with no
  certificate, or over plain TCP never joins, so it can neither subscribe nor publish;
- a peer with a valid certificate whose CN is not a pipeline node can neither publish on nor
  receive from robot/** (access control, default deny);
- a monitor (CN=crt-monitor) receives robot/** but cannot publish on it.
"""

from __future__ import annotations

import json
import subprocess
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns
from crt_bridge.tools.probe import synthetic_frame

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy" / "zenoh"
MAKE_CERTS = REPO / "deploy" / "tls" / "make-certs.sh"
KEY = "robot/cam/raw"


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, Path]:
    """The pipeline's CA and certificates (plus a monitor and a stranger), and a rogue CA."""
    good = tmp_path_factory.mktemp("certs")
    rogue = tmp_path_factory.mktemp("rogue")
    run = lambda *args: subprocess.run([str(MAKE_CERTS), *map(str, args)], check=True, capture_output=True)  # noqa: E731
    run(good)  # the defaults: router and the four pipeline nodes
    run(good, "crt-monitor", "stranger")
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


def deliveries(sender: zenoh.Session, receiver: zenoh.Session, seconds: float, until_first: bool = False) -> int:
    """Puts tagged payloads on ``KEY`` from ``sender`` every 50 ms for ``seconds`` and counts the
    ones ``receiver`` gets (tags keep a session's local loopback of its own puts out of it)."""
    tag = uuid.uuid4().bytes
    got: list[bytes] = []
    subscriber = receiver.declare_subscriber(KEY, lambda sample: got.append(sample.payload.to_bytes()))
    publisher = sender.declare_publisher(KEY)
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
    assert deliveries(vla, sim, 5, until_first=True) > 0, "crt pipeline nodes must reach each other both ways"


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
