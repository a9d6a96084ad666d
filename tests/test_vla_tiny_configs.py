"""SmolVLA and pi0.5 made here, offline: ``crt-vla-tiny`` writes a tiny VLM config, a tokenizer made
here and random weights as a LeRobot policy directory; the real ``crt-vla --policy.path`` loads it
through LeRobot's own classes and processors and answers a bus frame with a well-formed action.

Run with an empty hub cache and ``HF_HUB_OFFLINE=1``: anything that reached for the hub (a
tokenizer, a VLM config, weights) would fail here. In process, the same directory is loaded to
check what the node cannot show on the bus: the policy object is LeRobot's ``SmolVLAPolicy`` /
``PI05Policy``, and its weights are the file's (LeRobot's ``from_pretrained`` falls back to the
unloaded model with only a printed warning). Random weights: nothing here says the actions are good.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import math
import os
import shutil
import sys
import threading
import time

import numpy as np
import pytest
from conditions import health, holds_within

from crt_bridge.bus import HopPublisher, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import build_frame
from crt_bridge.bus.validate import DEFAULT_LIMITS, Rejection, decode_action

POLICY_CLASSES = {"smolvla": ("lerobot.policies.smolvla.modeling_smolvla", "SmolVLAPolicy"),
                  "pi05": ("lerobot.policies.pi05.modeling_pi05", "PI05Policy")}
EPISODE = 7
ACTION_DIM = 4  # Meta-World's


HUB_VARIABLES = ("HF_HOME", "HF_HUB_CACHE", "HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")


@pytest.fixture(scope="module")
def offline(tmp_path_factory) -> dict[str, str]:
    """The environment of every process here: offline, with an empty hub cache."""
    hub = tmp_path_factory.mktemp("empty-hub-cache")
    return {**os.environ, "HF_HOME": str(hub), "HF_HUB_CACHE": str(hub / "hub"), "HF_HUB_OFFLINE": "1",
            "TRANSFORMERS_OFFLINE": "1"}


@pytest.fixture(scope="module")
def made(tmp_path_factory, offline):
    """``crt-vla-tiny KIND DIR`` for each kind, once, in this process (the node's and this test's
    imports of torch, LeRobot and transformers are the slow part): kind -> DIR."""
    from crt_bridge.vla import tiny_vla

    root = tmp_path_factory.mktemp("tiny")
    out = {}
    with pytest.MonkeyPatch.context() as patch:
        for name in HUB_VARIABLES:
            patch.setenv(name, offline[name])
        for kind in POLICY_CLASSES:
            out[kind] = root / kind
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                assert tiny_vla.main([kind, str(out[kind])]) == 0
            assert printed.getvalue().strip() == str(out[kind].resolve())
    return out


@pytest.fixture
def in_process_offline(monkeypatch, offline):
    for name in HUB_VARIABLES:
        monkeypatch.setenv(name, offline[name])


def frame(step: int):
    rng = np.random.default_rng(step)
    return build_frame(task="metaworld/reach-v3", instruction="reach", episode=EPISODE, step=step, seed=0,
                       images={"corner2": rng.integers(0, 256, (120, 120, 3), dtype=np.uint8)},
                       state=rng.normal(size=39).astype(np.float32))


class Actions:
    """What crt-vla publishes on robot/action, by (episode, step)."""

    def __init__(self, session):
        self._seen: dict[tuple[int, int], object] = {}
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(keys.ACTION, self._on_action)

    def _on_action(self, sample) -> None:
        try:
            action = decode_action(sample.payload.to_bytes(), DEFAULT_LIMITS)
        except Rejection:
            return
        with self._lock:
            self._seen[(action.episode, action.step)] = action

    def get(self, step: int):
        with self._lock:
            return self._seen.get((EPISODE, step))


def answer(publisher: HopPublisher, actions: Actions, vla, step: int, patience: float):
    """Publishes the step's frame (again every 2 s: the first may meet a route not yet made) until its
    action comes back."""
    deadline = time.monotonic() + patience
    while True:
        assert vla.poll() is None, f"crt-vla exited ({vla.returncode}): {vla.stderr.read()[-3000:]}"
        assert time.monotonic() < deadline, f"no action for step {step} in {patience:.0f} s"
        publisher.publish(frame(step), now_unix_ns())
        if holds_within(lambda: actions.get(step) is not None, 2.0):
            return actions.get(step)


def weights_are_the_files(policy, path) -> None:
    from safetensors.torch import load_file

    saved = load_file(str(path / "model.safetensors"))
    state = policy.state_dict()
    assert saved, "model.safetensors is empty"
    differing = [key for key, tensor in saved.items() if key not in state or not state[key].equal(tensor)]
    assert not differing, f"{len(differing)} of {len(saved)} tensors not loaded, e.g. {differing[:3]}"


@pytest.mark.parametrize("kind", sorted(POLICY_CLASSES))
def test_tiny_policy_loads_through_lerobot_and_acts_on_a_bus_frame(kind, made, offline, in_process_offline, port,
                                                                   spawn):
    out = made[kind]
    files = {p.name for p in out.iterdir()}
    assert {"config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"} <= files
    assert not [p for p in out.rglob("*") if p.suffix in (".pkl", ".pt", ".bin", ".pth")]
    assert json.loads((out / "config.json").read_text())["type"] == kind

    session = open_session(port=port)
    try:
        vla = spawn(sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(out), "--input-key",
                    keys.CAM_RAW, "--zenoh-port", str(port), env=offline)
        # While the node loads: the same directory in process, LeRobot's class with the file's weights.
        from crt_bridge.vla.policy import load_policy

        loaded = load_policy(str(out))
        module, name = POLICY_CLASSES[kind]
        assert type(loaded.policy) is getattr(importlib.import_module(module), name)
        assert loaded.type == kind
        weights_are_the_files(loaded.policy, out)
        assert loaded.feature_map.image_features == {"observation.images.corner2": (3, 120, 120)}
        assert loaded.feature_map.state_dim == 4

        publisher = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = Actions(session)
        first = answer(publisher, actions, vla, 0, patience=120)
        second = answer(publisher, actions, vla, 1, patience=30)  # from the chunk the first step computed
        for step, action in ((0, first), (1, second)):
            values = list(action.action)
            assert (action.episode, action.step) == (EPISODE, step)
            assert len(values) == ACTION_DIM and all(math.isfinite(v) for v in values), values
            assert [hop.node for hop in action.hops] == ["sim-bridge", "crt-vla"]
        assert list(first.action) != list(second.action)
        report = health(session, "crt-vla")
        policy = report.components[0]
        assert (policy.role, policy.id, policy.path) == ("policy", kind, str(out))
        assert report.messages.failed == 0 and report.messages.out >= 2
    finally:
        session.close()


def test_pi05_without_sizes_on_stock_transformers_is_refused_before_it_is_built(made, in_process_offline, tmp_path):
    """A real pi0.5 checkpoint needs LeRobot's transformers fork; on stock transformers crt-vla says so
    at once rather than after building 13 GiB of model (LeRobot's own check comes after)."""
    from crt_bridge.vla.pi05_sizes import SIZES_FILE, fork_installed
    from crt_bridge.vla.policy import PolicyLoadError, load_policy

    if fork_installed():
        pytest.skip("LeRobot's transformers fork is installed: a real pi0.5 would be built here")
    out = tmp_path / "pi05"
    shutil.copytree(made["pi05"], out)
    (out / SIZES_FILE).unlink()
    with pytest.raises(PolicyLoadError, match="needs LeRobot's fork of transformers"):
        load_policy(str(out))
