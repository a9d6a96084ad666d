"""The lean LIBERO env against robosuite's stock one: same states, flags and (default) frames; the
render quality is honoured (fast: simplified visual meshes, the collision meshes as they are);
cameras nobody asked for are not rendered (sim-bridge/README.md)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

SIZE = 64
EPISODES = (0, 1)  # two: state left over from one episode would show in the next
STEPS = 10

VARIANTS = {
    "stock": {"stock_env": True, "render_quality": "default"},
    "default": {"render_quality": "default"},
    "fast": {"render_quality": "fast"},
}


def run(sim, episode: int, actions: np.ndarray) -> list:
    # robosuite's reset draws the fixtures' placement from NumPy's global generator: each variant
    # must draw the same numbers, as it would alone in its own process.
    np.random.seed(episode)
    observations = [sim.reset(episode)]
    observations += [sim.step(action) for action in actions]
    return observations


@functools.cache
def trajectories() -> dict:
    """Every variant through the same episodes and seeded actions, with its render settings after."""
    from crt_bridge.sim.libero import LiberoSim

    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(STEPS, 7))
    out = {}
    for name, options in VARIANTS.items():
        sim = LiberoSim("0", seed=0, width=SIZE, height=SIZE, **options)
        try:
            out[name] = {"obs": [o for episode in EPISODES for o in run(sim, episode, actions)],
                         "render": render_settings(sim)}  # fmt: skip
        finally:
            sim.close()
    return out


def render_settings(sim) -> dict:
    import mujoco

    context = sim._env.env.sim._render_context_offscreen
    model = sim._env.env.sim.model._model
    faces = {0: {}, 1: {}}  # per geom group (0: collision, 1: visual): mesh name -> triangles
    for geom in range(model.ngeom):
        if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_group[geom] in faces:
            mesh = model.geom_dataid[geom]
            faces[int(model.geom_group[geom])][mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, mesh)] = int(
                model.mesh_facenum[mesh])
    return {
        "shadow": int(context.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW]),
        "reflection": int(context.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION]),
        "samples": context.con.offSamples,
        "buffer": (context.con.offWidth, context.con.offHeight),
        "mesh_faces": faces,
    }


@pytest.mark.parametrize("variant", ["default", "fast"])
def test_the_same_actions_give_the_stock_env_states_rewards_and_success_flags(gl, variant):
    stock, lean = trajectories()["stock"]["obs"], trajectories()[variant]["obs"]
    assert len(stock) == len(lean) == len(EPISODES) * (STEPS + 1)
    for step, (a, b) in enumerate(zip(stock, lean, strict=True)):
        assert np.array_equal(a.state, b.state), f"step {step}: state {b.state} != stock {a.state}"
        assert (a.reward, a.success) == (b.reward, b.success), f"step {step}"
    # The trajectory really moved (a frozen arm would pass the comparison trivially).
    assert np.linalg.norm(stock[STEPS].state[:3] - stock[0].state[:3]) > 0.01


def test_default_quality_draws_exactly_the_stock_frames(gl):
    stock, lean = trajectories()["stock"]["obs"], trajectories()["default"]["obs"]
    for step, (a, b) in enumerate(zip(stock, lean, strict=True)):
        for camera in ("agentview", "wrist"):
            assert np.array_equal(a.images[camera], b.images[camera]), f"step {step}, {camera}"


def test_fast_quality_turns_off_shadows_reflections_and_multisampling(gl):
    runs = trajectories()
    settings = {k: v for k, v in runs["fast"]["render"].items() if k != "mesh_faces"}
    assert settings == {"shadow": 0, "reflection": 0, "samples": 0, "buffer": (SIZE, SIZE)}
    # "default" keeps robosuite's settings and meshes; only the buffer around the viewport is cut to size.
    assert runs["default"]["render"] == dict(runs["stock"]["render"], buffer=(SIZE, SIZE))
    assert runs["stock"]["render"]["samples"] > 0 and runs["stock"]["render"]["shadow"] == 1
    # And the frames show it: antialiasing off changes edges, not the scene.
    fast, default = runs["fast"]["obs"][0].images["agentview"], runs["default"]["obs"][0].images["agentview"]
    assert not np.array_equal(fast, default)
    assert np.abs(fast.astype(int) - default.astype(int)).mean() < 10


def test_fast_quality_draws_simplified_visual_meshes_and_the_physics_meshes_as_they_are(gl):
    fast, default = (trajectories()[name]["render"]["mesh_faces"] for name in ("fast", "default"))
    assert fast[0] == default[0]  # what collides is never touched (and the states agree: above)
    assert fast[1].keys() == default[1].keys()
    simplified = [mesh for mesh in fast[1] if fast[1][mesh] < default[1][mesh]]
    assert "basket_1_basket_vis" in simplified and fast[1]["basket_1_basket_vis"] <= 8000
    assert sum(fast[1].values()) < 0.5 * sum(default[1].values())
    assert all(fast[1][mesh] == default[1][mesh] for mesh in fast[1] if default[1][mesh] <= 4000)


def test_cameras_not_asked_for_are_not_rendered(gl, monkeypatch):
    from robosuite.utils.binding_utils import MjSim

    from crt_bridge.sim.libero import LiberoSim

    rendered = []
    original = MjSim.render

    def recording(self, *args, camera_name=None, **kwargs):
        rendered.append((camera_name, kwargs.get("width"), kwargs.get("height"), kwargs.get("depth")))
        return original(self, *args, camera_name=camera_name, **kwargs)

    # On the class: robosuite's hard reset makes a new MjSim every episode.
    monkeypatch.setattr(MjSim, "render", recording)
    sim = LiberoSim("0", seed=0, width=48, height=40, cameras=["wrist"])
    try:
        obs = sim.reset(0)
        obs = sim.step(np.zeros(7))
        computed = {name for name, observable in sim._env.env._observables.items() if observable.is_enabled()}
    finally:
        sim.close()
    assert rendered, "nothing was rendered: the recorder did not see robosuite's renders"
    assert set(rendered) == {("robot0_eye_in_hand", 48, 40, False)}
    assert set(obs.images) == {"wrist"} and obs.images["wrist"].shape == (40, 48, 3)
    # Nor are the observables nobody reads computed: only the state's and the camera's.
    assert computed == {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_eye_in_hand_image"}


def test_an_unknown_render_quality_is_a_clear_error():
    from crt_bridge.sim import make_simulator
    from crt_bridge.sim.libero import LiberoSim

    with pytest.raises(ValueError, match="render quality 'pretty'"):
        LiberoSim("0", seed=0, render_quality="pretty")
    with pytest.raises(ValueError, match="render quality 'pretty'"):
        make_simulator("libero_10/0", seed=0, width=32, height=32, render_quality="pretty")
    with pytest.raises(ValueError, match="Meta-World renders with the fast settings only"):
        make_simulator("metaworld/reach-v3", seed=0, width=32, height=32, render_quality="default")
