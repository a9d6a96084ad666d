"""Faults on the wire: network namespaces joined through a router's namespace by veth pairs, and
an impairment (delay, jitter, loss) on every link, for ``bench/wire_faults.py`` and its test.

The layout: the router's namespace ``<tag>-router`` holds the router's address (``ROUTER_ADDRESS``
on its loopback); each node's namespace ``<tag>-<node>`` has one veth ``wf0`` (10.77.k.2/30) whose
peer ``wf-k`` (10.77.k.1) is in the router's. Nothing is in the machine's own namespace and no
namespace has any other route: the test's traffic cannot leave its namespaces. Both ends of every
veth carry one MTU-sized packet per skb (``gso_max_segs 1``), so a loss draw is one packet's, not
a 64 KiB super-packet's.

Two ways to impair a link (``METHODS``):

- ``netem`` (where the kernel has ``sch_netem``): ``tc qdisc add dev <veth> root netem delay 50ms
  50ms loss 5%`` on both ends, each direction delayed and thinned by the kernel;
- ``nft-relay`` (the kernel here has no ``sch_netem``, no prio/fq qdisc, no matchall/basic
  classifier, no gact action and no nft ``queue``; it does have nftables): loss is the kernel's,
  ``numgen random`` drop rules on ``wf0``'s output and input hooks in the node's namespace, with a
  counter of every packet and one of every drop; delay and jitter are ``bench/delay_relay.py``'s, a
  relay in the node's namespace between the node (which connects to it on 127.0.0.1) and the router.
  The loss draws are the kernel's ``prandom`` (not seeded); the delays are.

``auto`` is netem where ``tc qdisc add ... netem`` succeeds in a scratch namespace, else nft-relay.
Everything is torn down by :meth:`Wire.teardown` (the namespaces deleted, which deletes their veths);
a wire whose process died without it (SIGKILL) is swept by the next :func:`sweep_stale`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

METHODS = ("auto", "netem", "nft-relay")
ROUTER_ADDRESS = "10.77.255.1"
# The port of the router in its namespace and of every relay in its node's: each namespace is
# private, so one fixed port serves them all.
PORT = 7447
TAG_PREFIX = "crtwf"
TABLE = "crt_wire_faults"
DEVICE = "wf0"
# nftables' numgen draws from [0, LOSS_SCALE): the loss rate's resolution is 1 / LOSS_SCALE.
LOSS_SCALE = 1_000_000


class WireError(RuntimeError):
    """A command that builds or reads the wire failed; the message has the command and its stderr."""


def run(*argv: str, check: bool = True, stdin: str | None = None) -> subprocess.CompletedProcess:
    done = subprocess.run(list(argv), input=stdin, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise WireError(f"`{' '.join(argv)}` failed ({done.returncode}): {done.stderr.strip()}")
    return done


@dataclass(frozen=True)
class Impairment:
    """The same on every link, each direction: netem's ``delay DELAY JITTER loss LOSS``."""

    delay_ms: float = 50.0
    jitter_ms: float = 50.0
    loss: float = 0.05  # the fraction of packets dropped, per direction

    def netem_args(self) -> list[str]:
        return ["delay", f"{self.delay_ms:g}ms", f"{self.jitter_ms:g}ms", "loss", f"{100 * self.loss:g}%"]

    def describe(self) -> str:
        return f"delay {self.delay_ms:g} ms ± {self.jitter_ms:g} ms, loss {100 * self.loss:g} % each way"


def problem(method: str) -> str | None:
    """Why this machine cannot build a wire of ``method`` (None: it can), found by trying: a
    scratch namespace with a veth pair, and nftables (``nft-relay``) or netem (``netem``) in it."""
    for tool in ("ip", "tc", "setpriv") + (("nft",) if method == "nft-relay" else ()):
        if shutil.which(tool) is None:
            return f"`{tool}` is not installed" + (" (apt-get install nftables)" if tool == "nft" else "")
    scratch = f"{TAG_PREFIX}{os.getpid()}-probe"
    try:
        made = run("ip", "netns", "add", scratch, check=False)
        if made.returncode != 0:
            return f"cannot create a network namespace (root and CAP_SYS_ADMIN needed): {made.stderr.strip()}"
        veth = run("ip", "-n", scratch, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if veth.returncode != 0:
            return f"cannot create a veth pair: {veth.stderr.strip()}"
        if method == "netem":
            netem = run("tc", "-n", scratch, "qdisc", "add", "dev", "p0", "root", "netem", "delay", "1ms", check=False)
            if netem.returncode != 0:
                return f"the kernel has no netem (`tc qdisc add ... netem`: {netem.stderr.strip()})"
        if method == "nft-relay":
            rules = (f"table inet {TABLE} {{\n chain c {{\n  type filter hook output priority 0; policy accept;\n"
                     f"  oifname \"p0\" numgen random mod {LOSS_SCALE} < 1 counter drop\n }}\n}}\n")
            nft = run("ip", "netns", "exec", scratch, "nft", "-f", "-", stdin=rules, check=False)
            if nft.returncode != 0:
                return f"nftables cannot add a numgen drop rule: {nft.stderr.strip()}"
        return None
    finally:
        run("ip", "netns", "del", scratch, check=False)


def resolve(method: str) -> str:
    """``auto`` -> netem where the kernel has it, else nft-relay; the others as they are."""
    if method != "auto":
        return method
    return "netem" if problem("netem") is None else "nft-relay"


def sweep_stale() -> list[str]:
    """Deletes the namespaces of wires whose process is gone (its pid is in the tag); returns them."""
    listed = run("ip", "netns", "list", check=False).stdout
    swept = []
    for line in listed.splitlines():
        name = line.split()[0] if line.split() else ""
        match = re.fullmatch(rf"{TAG_PREFIX}(\d+)-.+", name)
        if match and not Path(f"/proc/{match.group(1)}").exists():
            run("ip", "netns", "del", name, check=False)
            swept.append(name)
    return swept


class Wire:
    """The namespaces, links and impairment of one run. Built by :meth:`build`, gone after
    :meth:`teardown` (also as a context manager, on any exception)."""

    def __init__(self, nodes: list[str], impairment: Impairment, method: str, tag: str | None = None):
        if method not in ("netem", "nft-relay"):
            raise ValueError(f"method must be netem or nft-relay (resolve auto first), not {method!r}")
        self.nodes, self.impairment, self.method = list(nodes), impairment, method
        self.tag = tag or f"{TAG_PREFIX}{os.getpid()}"
        self.router_ns = f"{self.tag}-router"
        self._made: list[str] = []

    def ns(self, node: str) -> str:
        return self.router_ns if node == "router" else f"{self.tag}-{node}"

    def exec(self, node: str) -> list[str]:
        """The prefix that runs a command in ``node``'s namespace (``router``: the router's). The
        process dies with the one that started it (``setpriv --pdeathsig KILL``): a killed bench
        leaves no node behind. Both exec, so the pid is the command's."""
        return ["ip", "netns", "exec", self.ns(node), "setpriv", "--pdeathsig", "KILL"]

    def link(self, node: str) -> int:
        return self.nodes.index(node) + 1

    @property
    def relayed(self) -> bool:
        return self.method == "nft-relay"

    def client_endpoint(self) -> str:
        """Where every node connects: its relay on its own loopback, or the router across its veth."""
        return f"tcp/127.0.0.1:{PORT}" if self.relayed else f"tcp/{ROUTER_ADDRESS}:{PORT}"

    def router_endpoint(self) -> str:
        return f"tcp/{ROUTER_ADDRESS}:{PORT}"

    def build(self) -> None:
        self._add_ns(self.router_ns)
        run("ip", "-n", self.router_ns, "addr", "add", f"{ROUTER_ADDRESS}/32", "dev", "lo")
        for node in self.nodes:
            k, ns = self.link(node), self.ns(node)
            self._add_ns(ns)
            peer = f"wf-{k}"
            run("ip", "link", "add", DEVICE, "netns", ns, "gso_max_segs", "1", "type", "veth", "peer", "name", peer,
                "netns", self.router_ns, "gso_max_segs", "1")
            run("ip", "-n", ns, "addr", "add", f"10.77.{k}.2/30", "dev", DEVICE)
            run("ip", "-n", self.router_ns, "addr", "add", f"10.77.{k}.1/30", "dev", peer)
            run("ip", "-n", ns, "link", "set", DEVICE, "up")
            run("ip", "-n", self.router_ns, "link", "set", peer, "up")
            run("ip", "-n", ns, "route", "add", f"{ROUTER_ADDRESS}/32", "via", f"10.77.{k}.1", "dev", DEVICE)
            if self.method == "netem":
                for where, device in ((ns, DEVICE), (self.router_ns, peer)):
                    run("tc", "-n", where, "qdisc", "add", "dev", device, "root", "netem",
                        *self.impairment.netem_args())
            else:
                run("ip", "netns", "exec", ns, "nft", "-f", "-", stdin=self._rules())

    def _add_ns(self, ns: str) -> None:
        run("ip", "netns", "add", ns)
        self._made.append(ns)
        run("ip", "-n", ns, "link", "set", "lo", "up")

    def _rules(self) -> str:
        """Every packet through ``wf0`` counted, then ``loss`` of them dropped (and counted), each way."""
        below = round(self.impairment.loss * LOSS_SCALE)
        chains = []
        for chain, hook, match in (("egress", "output", "oifname"), ("ingress", "input", "iifname")):
            chains.append(f"  chain {chain} {{\n    type filter hook {hook} priority 0; policy accept;\n"
                          f"    {match} \"{DEVICE}\" counter comment \"packets\"\n"
                          f"    {match} \"{DEVICE}\" numgen random mod {LOSS_SCALE} < {below} counter drop "
                          "comment \"dropped\"\n  }")
        return f"table inet {TABLE} {{\n" + "\n".join(chains) + "\n}\n"

    def counters(self) -> dict[str, dict]:
        """Per node's link, per direction (``up``: node -> router, ``down``: router -> node): the
        packets that went in and those the impairment dropped (nftables' counters, or netem's)."""
        out = {}
        for node in self.nodes:
            if self.method == "netem":
                peer = f"wf-{self.link(node)}"
                out[node] = {"up": _netem_stats(self.ns(node), DEVICE), "down": _netem_stats(self.router_ns, peer)}
            else:
                out[node] = _nft_counters(self.ns(node))
        return out

    def teardown(self) -> None:
        """Deletes every namespace made (their veths go with them); safe to call twice."""
        while self._made:
            run("ip", "netns", "del", self._made.pop(), check=False)

    def __enter__(self) -> Wire:
        try:
            self.build()
        except BaseException:
            self.teardown()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.teardown()


def _nft_counters(ns: str) -> dict[str, dict]:
    listed = json.loads(run("ip", "netns", "exec", ns, "nft", "-j", "list", "table", "inet", TABLE).stdout)
    found: dict[str, dict] = {"up": {}, "down": {}}
    for item in listed["nftables"]:
        rule = item.get("rule")
        if not rule:
            continue
        direction = "up" if rule["chain"] == "egress" else "down"
        counter = next(e["counter"] for e in rule["expr"] if "counter" in e)
        found[direction][rule.get("comment", "?")] = counter["packets"]
    return {d: {"packets": c.get("packets", 0), "dropped": c.get("dropped", 0),
                "rate": c.get("dropped", 0) / c["packets"] if c.get("packets") else None} for d, c in found.items()}


def _netem_stats(ns: str, device: str) -> dict:
    shown = json.loads(run("tc", "-n", ns, "-s", "-j", "qdisc", "show", "dev", device).stdout)
    netem = next((q for q in shown if q.get("kind") == "netem"), {})
    sent, dropped = netem.get("packets", 0), netem.get("drops", 0)
    total = sent + dropped
    return {"packets": total, "dropped": dropped, "rate": dropped / total if total else None}
