"""What a Meta-World camera shows: the projection lands on the rendered goal marker, the depth span
and the centered square are the geometry they claim, and the two findings they support hold."""

from __future__ import annotations

import numpy as np
import pytest

from crt_bridge.sim.visibility import depth_span, under_centered_square


@pytest.mark.parametrize("camera", ["corner2", "topview"])
def test_projection_lands_on_the_rendered_goal_marker(gl, camera):
    from crt_bridge.sim.metaworld import MetaWorldSim, needs_flip
    from crt_bridge.sim.visibility import project

    size = 120
    sim = MetaWorldSim("reach-v3", seed=500, width=size, height=size, cameras=[camera])
    env = sim._env
    goal = env.model.site("goal").id
    try:
        for episode in range(3):
            shown = sim.reset(episode).images[camera].astype(int)
            rgba = env.model.site_rgba[goal].copy()
            env.model.site_rgba[goal][3] = 0.0  # the same scene without the marker
            hidden = sim.render()[camera].astype(int)
            env.model.site_rgba[goal] = rgba
            rows, cols = np.nonzero(np.abs(shown - hidden).sum(axis=2) > 30)
            assert len(rows) > 0, f"{camera}: the goal marker is not in the frame"
            u, v = project(env.model, env.data, camera, env._target_pos, size, needs_flip(camera))
            # Pixel (col, row) covers [col, col + 1): its centre is at col + 0.5.
            assert abs(cols.mean() + 0.5 - u) < 1.5 and abs(rows.mean() + 0.5 - v) < 1.5, (
                f"{camera} episode {episode}: projected ({u:.1f}, {v:.1f}), the marker is drawn at "
                f"({cols.mean() + 0.5:.1f}, {rows.mean() + 0.5:.1f})")
    finally:
        sim.close()


def test_depth_span_is_the_length_of_the_ray_inside_the_box():
    box = ([2.0, -1.0, -1.0], [3.0, 1.0, 1.0])
    assert depth_span([0, 0, 0], [1, 0, 0], *box) == pytest.approx(1.0)
    assert depth_span([0, 0, 0], [1, 1, 0], [1, 1, -1], [2, 2, 1]) == pytest.approx(np.sqrt(2))
    assert depth_span([0, 0, 0], [-1, 0, 0], *box) == 0.0  # the box is behind
    assert depth_span([0, 5, 0], [1, 5, 0], *box) == 0.0  # parallel to a slab it is outside of


def test_centered_square_covers_the_middle_side_share_of_the_frame():
    assert under_centered_square(60, 60, 120)
    assert under_centered_square(60 - 18, 60 + 18, 120)  # side 0.3 of 120: 36 px, ±18
    assert not under_centered_square(60 - 19, 60, 120)
    assert not under_centered_square(5, 5, 120)
    assert under_centered_square(5, 5, 120, side=1.0)


def test_reach_goal_depth_is_not_in_the_image_and_the_square_covers_its_workspace(gl):
    from crt_bridge.sim.visibility import task_sight

    reach = task_sight("reach-v3", seed=500, scenes=2, max_steps=60)
    assert reach.goal_is_free_marker
    assert reach.goal_depth_span_median > 0.05, "longer than reach's success radius along the line of sight"
    assert reach.object_hidden_at_start == reach.goal_hidden_at_start == reach.gripper_hidden_at_start == 1.0
    push = task_sight("push-v3", seed=500, scenes=1, max_steps=5)
    assert not push.goal_is_free_marker and push.goal_depth_span_median is None


def test_lerobot_camera_placement_survives_resets_and_frames_the_table_larger(gl):
    from crt_bridge.sim.metaworld import MetaWorldSim
    from crt_bridge.sim.visibility import pixels_per_cm

    stock = MetaWorldSim("reach-v3", seed=500, width=64, height=64)
    near = MetaWorldSim("reach-v3", seed=500, width=64, height=64, camera_placement="lerobot")
    try:
        for episode in range(2):
            stock.reset(episode), near.reset(episode)
            assert np.allclose(near._env.data.cam("corner2").xpos, (0.75, 0.075, 0.7))
            puck = near._env._get_pos_objects()[:3]
            assert (pixels_per_cm(near._env.model, near._env.data, "corner2", puck, 64)
                    > 1.3 * pixels_per_cm(stock._env.model, stock._env.data, "corner2", puck, 64))
    finally:
        stock.close()
        near.close()
    with pytest.raises(ValueError, match="camera placement"):
        MetaWorldSim("reach-v3", seed=0, width=32, height=32, camera_placement="closer")
