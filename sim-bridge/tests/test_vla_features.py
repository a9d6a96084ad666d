"""Frame -> policy input mapping (crt_bridge.vla.features): cameras, state slices, resizing."""

import numpy as np
import pytest

from crt_bridge.vla.features import (
    STATE_KEY,
    FeatureMap,
    FeatureMappingError,
    image_chw,
    parse_camera_map,
    proprio_state,
    quat_to_axis_angle,
)


def test_metaworld_state_is_hand_and_gripper_only():
    state = np.arange(39, dtype=np.float32)
    assert proprio_state("metaworld/reach-v3", state).tolist() == [0, 1, 2, 3]


def test_libero_state_turns_the_quaternion_into_axis_angle():
    half = np.sqrt(0.5)
    state = [0.1, 0.2, 0.3, 0.0, 0.0, half, half, 0.04, -0.04]  # 90 degrees about z, x y z w
    out = proprio_state("libero_10/0", state)
    assert out.shape == (8,)
    np.testing.assert_allclose(out[:3], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(out[3:6], [0.0, 0.0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(out[6:], [0.04, -0.04])
    np.testing.assert_allclose(quat_to_axis_angle(np.array([0.0, 0.0, 0.0, 1.0])), 0.0)
    with pytest.raises(FeatureMappingError):
        proprio_state("libero_10/0", state[:7])


def test_libero_privileged_scene_after_the_state_never_reaches_the_policy():
    state = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0, 0.04, -0.04]
    scene = [9.0] * 40  # what --privileged-state appends for the scripted experts
    np.testing.assert_array_equal(proprio_state("libero_10/3", state + scene), proprio_state("libero_10/3", state))


def test_image_becomes_chw_float_in_unit_range_and_is_resized_to_the_feature():
    pixels = np.zeros((120, 120, 3), dtype=np.uint8)
    pixels[..., 0] = 255
    image = image_chw(pixels, (3, 120, 120))
    assert image.shape == (3, 120, 120) and image.dtype == np.float32
    assert image[0].min() == 1.0 and image[1:].max() == 0.0
    resized = image_chw(pixels, (3, 64, 96))
    assert resized.shape == (3, 64, 96)
    np.testing.assert_allclose(resized[0], 1.0)
    with pytest.raises(FeatureMappingError):
        image_chw(np.zeros((8, 8), dtype=np.uint8))


def test_cameras_map_by_name_by_override_or_as_the_only_one():
    frame = {"corner2": np.full((4, 4, 3), 10, np.uint8), "wrist": np.full((4, 4, 3), 200, np.uint8)}
    by_name = FeatureMap({"observation.images.wrist": (3, 4, 4)}, state_dim=4)
    obs = by_name.observation("metaworld/reach-v3", frame, np.zeros(39), "reach")
    assert set(obs) == {"observation.images.wrist", STATE_KEY, "task"}
    assert obs["task"] == "reach"
    np.testing.assert_allclose(obs["observation.images.wrist"], 200 / 255, rtol=1e-6)

    override = FeatureMap({"observation.images.image": (3, 4, 4)}, camera_map=parse_camera_map(["image=corner2"]))
    np.testing.assert_allclose(override.observation("x/y", frame, [])["observation.images.image"], 10 / 255, rtol=1e-6)

    only = FeatureMap({"observation.images.image": (3, 4, 4)})
    single = {"agentview": frame["corner2"]}
    assert "observation.images.image" in only.observation("x/y", single, [])
    with pytest.raises(FeatureMappingError, match="camera-map"):
        only.observation("x/y", frame, [])  # two cameras, no name match: ambiguous


def test_state_width_must_match_the_policy():
    feature_map = FeatureMap({}, state_dim=8)
    with pytest.raises(FeatureMappingError, match="8-float"):
        feature_map.observation("metaworld/reach-v3", {}, np.zeros(39))


def test_camera_map_syntax_is_checked():
    assert parse_camera_map(["observation.images.top=corner"]) == {"observation.images.top": "corner"}
    with pytest.raises(FeatureMappingError):
        parse_camera_map(["nocamera"])


def test_libero_policies_see_lerobots_180_degree_turn_of_the_raw_render():
    """The bus frame is robosuite's render flipped upright (raw[::-1]); LeRobot's LiberoProcessorStep
    hands policies raw[::-1, ::-1]. Meta-World frames reach the policy as they are."""
    raw = np.random.default_rng(0).integers(0, 256, (8, 12, 3), dtype=np.uint8)
    bus = np.ascontiguousarray(raw[::-1])
    fmap = FeatureMap({"observation.images.agentview": (3, 8, 12)})
    seen = fmap.observation("libero_10/0", {"agentview": bus}, [0.0] * 9)["observation.images.agentview"]
    np.testing.assert_array_equal(seen, image_chw(np.ascontiguousarray(raw[::-1, ::-1])))
    mw = FeatureMap({"observation.images.corner2": (3, 8, 12)})
    seen = mw.observation("metaworld/reach-v3", {"corner2": bus}, [0.0] * 39)["observation.images.corner2"]
    np.testing.assert_array_equal(seen, image_chw(bus))
