"""crt-vla's loading path: a LeRobot checkpoint directory through LeRobot's own classes and
processors, the action for a frame, and the errors for a missing or an unreachable checkpoint."""

import subprocess
import sys

import numpy as np
import pytest

from crt_bridge.bus.frames import build_frame
from crt_bridge.vla.policy import Actor, PolicyLoadError, load_policy, resolve_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    out = tmp_path_factory.mktemp("policy")
    random_checkpoint(out, size=32, seed=3)
    return out


def frame(episode: int, step: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return build_frame(task="metaworld/reach-v3", instruction="reach", episode=episode, step=step, seed=0,
                       images={"corner2": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)},
                       state=rng.normal(size=39).astype(np.float32))


def test_checkpoint_round_trips_through_lerobot_and_acts(checkpoint):
    files = {p.name for p in checkpoint.iterdir()}
    assert {"config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"} <= files
    assert not [name for name in files if name.endswith((".pkl", ".pt", ".bin"))]
    loaded = load_policy(str(checkpoint))
    assert loaded.type == "crt_pixel"
    assert loaded.feature_map.image_features == {"observation.images.corner2": (3, 32, 32)}
    assert loaded.feature_map.state_dim == 4
    actor = Actor(loaded)
    first = actor.act(frame(0, 0))
    assert first.shape == (4,) and np.all(np.abs(first) <= 1.0)
    np.testing.assert_array_equal(actor.act(frame(0, 0)), first)  # deterministic
    assert not np.array_equal(actor.act(frame(0, 1, seed=1)), first)  # it looks at its input
    actor.act(frame(1, 0))
    assert actor.resets == 3  # each step 0 (and each new episode) resets the policy


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(PolicyLoadError, match="no checkpoint directory"):
        resolve_checkpoint(str(tmp_path / "nope"))
    with pytest.raises(PolicyLoadError, match="config.json, model.safetensors missing"):
        resolve_checkpoint(str(tmp_path))


def test_hub_id_offline_and_uncached_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path))
    with pytest.raises(PolicyLoadError, match="HF_HUB_OFFLINE=1 and it is not in the local hub cache"):
        resolve_checkpoint("lerobot/smolvla_base")


def test_node_exits_2_with_the_reason(tmp_path):
    result = subprocess.run([sys.executable, "-m", "crt_bridge.vla.node", "--policy.path", str(tmp_path / "x")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "no checkpoint directory" in result.stderr
