"""The nodes an evaluation needs, on one bus: found running, or started and later stopped.

Every node is probed the same way, by its health (``robot/health/<node>``, a ``crt.v1.NodeHealth``),
and a node that was already running is accepted only if it runs what this evaluation asked for
(the crt-node's model hash, gate and threshold; the policy node's policy hash), so ``results.json``
can never name a model that was not the one running. Conditions are set through the nodes' config
queryables (``robot/config/corrupt``, ``robot/config/vla``).
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from crt_bridge.binaries import MissingBinary, rust_binary
from crt_bridge.bus import Refused, Unanswered, ask, keys
from crt_bridge.bus.health import file_sha256, read_health
from crt_bridge.bus.wire import CorruptionConfig, NodeHealth, VlaConfig
from crt_bridge.eval.table import Condition

log = logging.getLogger("crt-eval")
# What crt-vla does when a restored frame is late or missing, in every evaluation (see ensure).
EVAL_RESTORER_LOSS = "hold"

CORRUPT_NODE, CRT_NODE, POLICY_NODE = "corrupt-node", "crt-node", "crt-vla"


class EvalError(RuntimeError):
    """The evaluation cannot go on; the message says why and what to do."""


@dataclass(frozen=True)
class GraphPlan:
    """What the graph must run, from the command line."""

    zenoh_port: int
    corruption_seed: int
    needs_crt: bool
    model: Path | None  # None when no condition restores
    gate: str
    detector: Path | None
    threshold: float
    crt_threads: int
    policy_path: Path
    bin_dir: str | None
    logs: Path
    vla_record: Path | None = None


def probe(session, node: str, patience: float) -> NodeHealth | None:
    """The node's health, or None when no such node answers within ``patience`` seconds."""
    try:
        return read_health(session, node, patience=patience)
    except Unanswered:
        return None


def wait_for(session, node: str, process: subprocess.Popen, timeout: float) -> NodeHealth:
    """The health of a node this evaluation started, once it answers; fails if it exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        health = probe(session, node, patience=1.0)
        if health is not None:
            return health
        if process.poll() is not None:
            raise EvalError(f"{node} exited with {process.returncode} before answering on {keys.health(node)} "
                            "(its log is in the run's logs/ folder)")
    raise EvalError(f"{node} did not answer on {keys.health(node)} within {timeout:.0f} s")


def terminate(process: subprocess.Popen) -> None:
    """SIGTERM (the nodes stop cleanly on it), SIGKILL after 10 s."""
    if process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)


def component(health: NodeHealth, role: str):
    for part in health.components:
        if part.role == role:
            return part
    return None


class Graph:
    """Starts the nodes that do not answer, checks the ones that do, and stops only its own."""

    def __init__(self, session, plan: GraphPlan):
        self.session = session
        self.plan = plan
        self.started: list[tuple[str, subprocess.Popen]] = []
        self.health: dict[str, NodeHealth] = {}

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        self.plan.logs.mkdir(parents=True, exist_ok=True)
        stderr = (self.plan.logs / f"{name}.log").open("w")
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1")}
        process = subprocess.Popen(argv, stdout=stderr, stderr=subprocess.STDOUT, env=env)
        self.started.append((name, process))
        log.info("started %s (pid %d): %s", name, process.pid, " ".join(argv))
        return process

    def _binary(self, name: str) -> str:
        try:
            return str(rust_binary(name, self.plan.bin_dir, profile="release"))
        except MissingBinary as missing:
            raise EvalError(str(missing)) from missing

    def ensure(self) -> None:
        """Every node the plan needs is up and runs what the plan says."""
        plan, bus = self.plan, ["--zenoh-port", str(self.plan.zenoh_port)]
        health = probe(self.session, CORRUPT_NODE, patience=1.0)
        if health is None:
            process = self._spawn(CORRUPT_NODE, [self._binary(CORRUPT_NODE), "--corruption", "none", "--seed",
                                                 str(plan.corruption_seed), *bus])
            health = wait_for(self.session, CORRUPT_NODE, process, 30)
        self.health[CORRUPT_NODE] = health
        if plan.needs_crt:
            self.health[CRT_NODE] = self._ensure_crt_node(bus)
        health = probe(self.session, POLICY_NODE, patience=1.0)
        if health is None:
            # In lockstep the simulator waits for every action, so a restored frame that is late
            # is waited for (hold), never replaced by its corrupted one: a +crt row acts on
            # restored frames only. A crt-node that is gone shows as a recorded lockstep timeout.
            argv = [sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(plan.policy_path),
                    "--input-key", keys.CAM_RAW, "--on-restorer-loss", EVAL_RESTORER_LOSS, *bus]
            if plan.vla_record:
                argv += ["--record", str(plan.vla_record)]
            health = wait_for(self.session, POLICY_NODE, self._spawn(POLICY_NODE, argv), 180)
        self._check_policy(health)
        self.health[POLICY_NODE] = health

    def _ensure_crt_node(self, bus: list[str]) -> NodeHealth:
        plan = self.plan
        health = probe(self.session, CRT_NODE, patience=1.0)
        if health is None:
            if not plan.model.is_file():
                raise EvalError(f"CRT model {plan.model} not found (train/export it, see models/README, "
                                "or pass --model)")
            gate = []
            if plan.gate == "detect":
                if plan.detector is None or not plan.detector.is_file():
                    raise EvalError(f"detector {plan.detector} not found (see models/README, or pass --detector)")
                gate = ["--gate", "detect", "--detector", str(plan.detector), "--threshold", str(plan.threshold)]
            elif plan.gate != "always":
                gate = ["--gate", plan.gate]
            argv = [self._binary(CRT_NODE), "--model", str(plan.model), "--threads", str(plan.crt_threads), *gate, *bus]
            health = wait_for(self.session, CRT_NODE, self._spawn(CRT_NODE, argv), 60)
        self._check_crt_node(health)
        return health

    def restart_crt_node(self, plan: GraphPlan) -> None:
        """A crt-node for another plan (e.g. the detect gate of the gated rows). Only a crt-node
        this evaluation started is replaced; one found running stays someone else's."""
        own = [(name, process) for name, process in self.started if name == CRT_NODE]
        if not own:
            raise EvalError("the running crt-node was not started by this evaluation, so it cannot be switched "
                            f"to gate {plan.gate!r}: stop it or run on another --zenoh-port")
        for entry in own:
            name, process = entry
            terminate(process)
            self.started.remove(entry)
            log.info("stopped %s (exit %s) for a crt-node with gate %s", name, process.returncode, plan.gate)
        self.plan = plan
        self.health[CRT_NODE] = self._ensure_crt_node(["--zenoh-port", str(plan.zenoh_port)])

    def _check_crt_node(self, health: NodeHealth) -> None:
        """A crt-node found running decides what +crt means: it must be the one asked for."""
        plan, problems = self.plan, []
        model = component(health, "model")
        if model is None or model.sha256 != file_sha256(plan.model):
            problems.append(f"its model is {model.path if model else '?'}, not {plan.model} (sha256 differs)")
        if health.settings.get("gate", "always") != plan.gate:
            problems.append(f"it gates {health.settings.get('gate')!r}, not {plan.gate!r}")
        if plan.gate == "detect":
            detector = component(health, "detector")
            if detector is None or plan.detector is None or detector.sha256 != file_sha256(plan.detector):
                problems.append(f"its detector is not {plan.detector}")
            if float(health.settings.get("threshold", "nan")) != plan.threshold:
                problems.append(f"its threshold is {health.settings.get('threshold')}, not {plan.threshold}")
        if problems:
            raise EvalError("the running crt-node is not the one asked for: " + "; ".join(problems)
                            + ": stop it or run on another --zenoh-port")

    def _check_policy(self, health: NodeHealth) -> None:
        from crt_bridge.bus.health import directory_sha256

        policy = component(health, "policy")
        path = self.plan.policy_path
        wanted = directory_sha256(path) if path.is_dir() else None
        if policy is None or (wanted is not None and policy.sha256 != wanted):
            raise EvalError(f"the running crt-vla acts with {policy.path if policy else '?'}, not {path} "
                            "(sha256 differs): stop it or run on another --zenoh-port")
        loss = health.settings.get("on_restorer_loss")
        if loss != EVAL_RESTORER_LOSS:
            raise EvalError(f"the running crt-vla answers a lost restored frame with {loss!r}, not "
                            f"{EVAL_RESTORER_LOSS!r}: a +crt row could act on corrupted frames; stop it or run on "
                            "another --zenoh-port")

    def configure(self, condition: Condition) -> None:
        """corrupt-node applies the condition's corruption, crt-vla reads its frame key."""
        wanted = CorruptionConfig(spec=condition.corruption, seed=self.plan.corruption_seed)
        got = CorruptionConfig.FromString(self._ask(keys.CONFIG_CORRUPT, wanted.SerializeToString(), CORRUPT_NODE))
        if got.seed != wanted.seed:
            raise EvalError(f"corrupt-node took seed {got.seed}, not {wanted.seed}")
        vla = VlaConfig.FromString(self._ask(keys.CONFIG_VLA, VlaConfig(input_key=condition.input_key)
                                             .SerializeToString(), POLICY_NODE))
        if vla.input_key != condition.input_key:
            raise EvalError(f"crt-vla did not switch to {condition.input_key}")
        log.info("condition %s: corrupt-node %r seed %d, crt-vla on %s", condition.name, got.spec, got.seed,
                 vla.input_key)

    def _ask(self, key: str, payload: bytes, node: str) -> bytes:
        try:
            return ask(self.session, key, payload, patience=5.0)
        except Unanswered as err:
            raise EvalError(f"{node} stopped answering on {key}") from err
        except Refused as err:
            raise EvalError(str(err)) from err

    def identities(self) -> dict[str, dict]:
        """What each node reported running, for results.json (read back, not taken from the CLI)."""
        return {
            node: {
                "program": health.program,
                "components": [{"role": c.role, "id": c.id, "sha256": c.sha256, "path": c.path}
                               for c in health.components],
                "settings": dict(health.settings),
            }
            for node, health in self.health.items()
        }

    def stop(self) -> None:
        for name, process in reversed(self.started):
            terminate(process)
            log.info("stopped %s (exit %s)", name, process.returncode)
