"""LIBERO scenes: an episode's scene depends on (seed, episode) only; physics without a renderer is
the same physics; the privileged scene's layout comes from the BDDL and matches the live env."""

from __future__ import annotations

import numpy as np
import pytest

# The study scene: its desk caddy is a fixture, placed by a draw at every reset (init states do
# not set fixtures: they are model body positions, not joints).
TASK = "5"


def _initial(sim, episode: int) -> dict:
    obs = sim.reset(episode)
    env = sim._env.env
    return {
        "scene": list(obs.info["scene"]),
        "state": obs.state.copy(),
        "sim": env.sim.get_state().flatten().copy(),
        "body_pos": env.sim.model.body_pos.copy(),
    }


def test_an_episodes_scene_does_not_depend_on_the_episodes_reset_before_it(gl):
    from crt_bridge.sim.libero import LiberoSim

    sim = LiberoSim(TASK, seed=3, cameras=[], privileged_state=True)
    try:
        before = np.random.get_state()[1].copy()
        first = _initial(sim, 0)
        # The reset draws from its own generator and gives NumPy's global one back as it was.
        assert np.array_equal(np.random.get_state()[1], before)
        other = _initial(sim, 1)
        np.random.seed(12345)  # whatever else the process did with the global generator
        again = _initial(sim, 0)
    finally:
        sim.close()
    for key in ("scene", "state", "sim", "body_pos"):
        assert np.array_equal(np.asarray(first[key]), np.asarray(again[key])), key
    # The fixture placement is drawn, not fixed: another episode puts the caddy elsewhere.
    assert first["scene"][0] == 0.0 and other["scene"][0] == 1.0
    assert first["scene"][1:] != other["scene"][1:]


def test_physics_without_cameras_is_the_physics_with_them(gl):
    from crt_bridge.sim.libero import LiberoSim

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(15, 7))
    runs = []
    for cameras in ([], ["wrist"]):
        sim = LiberoSim(TASK, seed=0, width=32, height=32, cameras=cameras, privileged_state=True)
        try:
            states = [sim.reset(2).state]
            for action in actions:
                obs = sim.step(action)
                states.append(obs.state)
            runs.append((np.array(states), obs.images))
        finally:
            sim.close()
    (bare, no_images), (rendered, images) = runs
    assert no_images == {} and set(images) == {"wrist"}
    assert np.array_equal(bare, rendered)


def test_the_layout_comes_from_the_bddl_goal_and_reads_back_by_name():
    from crt_bridge.sim.libero_scene import ENTITY_LEN, JOINT_LEN, PROPRIO_LEN, SceneLayoutError, layout_for

    for index in range(10):
        layout = layout_for(f"libero_10/{index}")
        named = {arg for predicate in layout.goal for arg in predicate[1:]}
        assert named <= set(layout.entities)
        assert len(set(layout.entities)) == len(layout.entities)
        assert layout.length == ENTITY_LEN * len(layout.entities) + JOINT_LEN * len(layout.joints)
    layout = layout_for("libero_10/3")
    assert layout.goal == (("close", "white_cabinet_1_bottom_region"),
                           ("in", "akita_black_bowl_1", "white_cabinet_1_bottom_region"))  # fmt: skip
    assert layout.joints == tuple(f"white_cabinet_1_{level}_level" for level in ("top", "middle", "bottom"))
    vector = np.arange(PROPRIO_LEN + layout.length, dtype=np.float64)
    scene = layout.parse(vector)
    assert np.array_equal(scene.eef_pos, [0, 1, 2]) and np.array_equal(scene.gripper, [7, 8])
    bowl = scene.entities["akita_black_bowl_1"]
    assert np.array_equal(bowl.pos, [9, 10, 11]) and np.array_equal(bowl.hi, [19, 20, 21])
    assert scene.joints["white_cabinet_1_bottom_level"].qpos == vector[-JOINT_LEN]
    with pytest.raises(SceneLayoutError, match="--privileged-state"):
        layout.parse(vector[:PROPRIO_LEN])
