"""The LIBERO CRT's frames from task demonstrations (``crt-dataset libero --expert``): the scripted
expert's successful episodes, from the init states of the set's purpose only, the frames as the bus
carries them; a held-out set cannot be drawn from the training seeds, a training set cannot reach a
test seed, and a held-out set stays marked so when paired (what crt-train refuses)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from crt_bridge.data.recorders import record_libero_expert
from crt_bridge.sim.seeds import (
    DEV_INIT_STATES,
    LIBERO_INIT_STATES,
    TEST_INIT_STATES,
    TRAINING_INIT_STATES,
    libero_scene,
)

SIZE = 64
TASK = 5  # libero_10/5: the shortest expert episode (~223 steps)


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_each_purpose_draws_only_its_own_init_states():
    for purpose, states in (("train", TRAINING_INIT_STATES), ("dev", DEV_INIT_STATES), ("test", TEST_INIT_STATES)):
        scenes = [libero_scene(purpose, 7, attempt) for attempt in range(3 * len(states))]
        assert {variation % LIBERO_INIT_STATES for _, variation in scenes} == set(states)
        assert len(set(scenes)) == len(scenes), f"{purpose}: a scene is drawn twice"
    # The first pass is the init states themselves, then the same starts with the fixtures elsewhere.
    assert libero_scene("dev", 500, 0) == (500, 30)
    assert libero_scene("dev", 500, 5) == (500, 80)


@pytest.mark.parametrize(("purpose", "seed", "message"), [
    ("train", 1000, "reserved for the test protocols"),
    ("dev", 0, "drawn from the dev seeds"),
    ("test", 500, "drawn from the test seeds"),
])
def test_a_set_is_refused_a_seed_outside_its_purpose(tmp_path, purpose, seed, message):
    with pytest.raises(ValueError, match=message):
        record_libero_expert(tmp_path / "set", [TASK], episodes=1, seed=seed, width=SIZE, height=SIZE,
                             cameras=["agentview"], purpose=purpose)
    assert not (tmp_path / "set" / "index.jsonl").exists()


def test_only_expert_sets_have_a_purpose(console_script):
    import subprocess

    run = subprocess.run([console_script("crt-dataset"), "libero", "/nonexistent", "--purpose", "dev",
                          "--seed", "500"], capture_output=True, text=True)
    assert run.returncode == 2 and "--purpose is for --expert sets" in run.stderr


def test_a_dev_set_is_a_successful_demonstration_from_a_dev_init_state(gl, tmp_path, console_script):
    """SLOW (~40-70 s): one whole expert episode of libero_10/5 at 64², one camera."""
    import subprocess

    from crt_bridge.sim.libero import LiberoSim

    out = tmp_path / "dev"
    run = subprocess.run([console_script("crt-dataset"), "libero", str(out), "--expert", "--task", str(TASK),
                          "--episodes", "1", "--width", str(SIZE), "--camera", "agentview", "--every", "50",
                          "--purpose", "dev", "--seed", "500"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    meta = json.loads((out / "meta.json").read_text())
    assert (meta["purpose"], meta["render_quality"], meta["tasks"]) == ("dev", "fast", [f"libero_10/{TASK}"])
    (episode,) = _lines(out / "episodes.jsonl")
    assert episode["success"] and episode["init_state"] in DEV_INIT_STATES and 100 < episode["steps"] < 520
    rows = _lines(out / "index.jsonl")
    assert [row["step"] for row in rows] == list(range(0, episode["steps"] + 1, 50))
    assert {row["camera"] for row in rows} == {"agentview"}

    # The first frame is the scene's start as the simulator puts it on the bus (upright, not the
    # policy's mirrored view).
    sim = LiberoSim(str(TASK), seed=500, width=SIZE, height=SIZE, cameras=["agentview"], render_quality="fast",
                    privileged_state=True)
    try:
        start = sim.reset(0, tuple(episode["scene"])).images["agentview"]
    finally:
        sim.close()
    np.testing.assert_array_equal(np.asarray(Image.open(out / rows[0]["path"]).convert("RGB")), start)

    # Paired through the engine, it stays marked held out where crt-train looks (its clean set's meta).
    from crt_bridge.data.pairs import build_pairs

    pairs = tmp_path / "dev-lines"
    assert build_pairs(out, pairs, spec="horizontal-lines:0.5", seed=500) == len(rows)
    assert json.loads((pairs / "clean" / "meta.json").read_text())["purpose"] == "dev"
