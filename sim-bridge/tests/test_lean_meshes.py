"""The fast LIBERO renders' simplified visual meshes: only meshes drawn for the eye are replaced, the
copy keeps the shape and is cached, and the physics of a model is the same with it as without."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from crt_bridge.sim.lean_meshes import LeanMeshes, Mesh, _asset_mesh, simplify, write_msh


def sphere_soup(path, rings: int = 30, segments: int = 60) -> int:
    """A UV sphere of radius 0.1 written as a triangle soup (every corner its own vertex, as the
    scanned LIBERO objects are), with texture coordinates; returns its triangle count."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    grid = np.stack(np.meshgrid(theta, phi, indexing="ij"), -1)
    points = 0.1 * np.stack([np.sin(grid[..., 0]) * np.cos(grid[..., 1]), np.sin(grid[..., 0]) * np.sin(grid[..., 1]),
                             np.cos(grid[..., 0])], -1)
    uv = np.stack([grid[..., 1] / (2 * np.pi), grid[..., 0] / np.pi], -1)
    corners = []
    for i in range(rings):
        for j in range(segments):
            a, b, c, d = (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)
            corners += [(a, b, c), (a, c, d)]
    corners = np.array(corners)  # (m, 3, 2) grid indices
    vertices = points[corners[..., 0], corners[..., 1]].reshape(-1, 3)
    texcoords = uv[corners[..., 0], corners[..., 1]].reshape(-1, 2)
    normals = vertices / np.maximum(np.linalg.norm(vertices, axis=1, keepdims=True), 1e-9)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    write_msh(path, Mesh(vertices, faces, normals, texcoords))
    return len(faces)


def model_xml(mesh_file, *, visual_group: str = "1", inertia: str = "0 0") -> str:
    return f"""<mujoco>
  <compiler inertiagrouprange="{inertia}"/>
  <asset>
    <mesh name="ball_vis" file="{mesh_file}" scale="2 2 2"/>
    <mesh name="ball_col" file="{mesh_file}"/>
  </asset>
  <worldbody>
    <light pos="0 0 2"/>
    <body name="ball" pos="0 0 0.5">
      <freejoint/>
      <geom type="mesh" mesh="ball_col" group="0"/>
      <geom type="mesh" mesh="ball_vis" group="{visual_group}" contype="0" conaffinity="0"/>
    </body>
    <geom type="plane" size="1 1 0.1"/>
  </worldbody>
</mujoco>"""


def mesh_files(xml: str) -> dict[str, str]:
    return {mesh.get("name"): mesh.get("file") for mesh in ET.fromstring(xml).iter("mesh")}


def test_only_the_visual_mesh_is_replaced_and_the_physics_is_the_same(tmp_path):
    from crt_bridge.sim.gl import configure_gl

    configure_gl()  # mujoco reads MUJOCO_GL at its first import: never at this module's collection
    import mujoco

    source = tmp_path / "ball.msh"
    assert sphere_soup(source) == 3600
    xml = model_xml(source)
    lean = LeanMeshes(max_faces=400, cache_dir=tmp_path / "cache")(xml)
    files = mesh_files(lean)
    assert files["ball_col"] == str(source)  # the physics' mesh is never touched
    assert files["ball_vis"] != str(source) and files["ball_vis"].startswith(str(tmp_path / "cache"))
    assert "scale" not in next(m for m in ET.fromstring(lean).iter("mesh") if m.get("name") == "ball_vis").attrib

    before, after = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(lean)
    visual = mujoco.mj_name2id(after, mujoco.mjtObj.mjOBJ_MESH, "ball_vis")
    assert after.mesh_facenum[visual] <= 2 * 400 < before.mesh_facenum[visual]
    assert np.array_equal(before.body_mass, after.body_mass) and np.array_equal(before.body_inertia, after.body_inertia)
    runs = []
    for model in (before, after):
        data = mujoco.MjData(model)
        for _ in range(300):  # the ball falls onto the plane and settles
            mujoco.mj_step(model, data)
        runs.append(data.qpos.copy())
    assert np.array_equal(*runs)


def test_the_copy_keeps_the_shape_and_its_texture_coordinates(tmp_path):
    source = tmp_path / "ball.msh"
    sphere_soup(source)
    original = _asset_mesh(str(source), "2 2 2")
    lean = simplify(original, 400)
    assert 300 <= len(lean.faces) <= 800
    assert len(lean.normals) == len(lean.vertices) == len(lean.texcoords)
    # Every kept vertex is still on the sphere of radius 0.2 (scaled), and it spans the same box.
    radius = np.linalg.norm(lean.vertices, axis=1)
    assert np.allclose(radius, 0.2, atol=0.01)
    assert np.allclose(lean.vertices.min(0), original.vertices.min(0), atol=0.02)
    assert np.allclose(lean.vertices.max(0), original.vertices.max(0), atol=0.02)
    assert lean.texcoords.min() >= 0 and lean.texcoords.max() <= 1


def test_copies_are_made_once_and_small_meshes_are_left_alone(tmp_path):
    source = tmp_path / "ball.msh"
    sphere_soup(source)
    cache = tmp_path / "cache"
    first = LeanMeshes(max_faces=400, cache_dir=cache)(model_xml(source))
    made = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    again = LeanMeshes(max_faces=400, cache_dir=cache)(model_xml(source))  # another process: the cache
    assert mesh_files(again) == mesh_files(first)
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == made
    # Under the cap: the original is drawn, and the XML comes back as it was.
    assert LeanMeshes(max_faces=10_000, cache_dir=cache)(model_xml(source)) == model_xml(source)


@pytest.mark.parametrize("why", ["not in the visual group", "group 1 carries mass"])
def test_a_mesh_that_may_matter_to_the_physics_is_never_replaced(tmp_path, why):
    source = tmp_path / "ball.msh"
    sphere_soup(source)
    xml = model_xml(source, visual_group="0") if why.startswith("not") else model_xml(source, inertia="0 2")
    assert LeanMeshes(max_faces=400, cache_dir=tmp_path / "cache")(xml) == xml
