"""Visual meshes with fewer triangles, for the fast LIBERO renders.

On this machine the renderer is a software rasterizer (Mesa's llvmpipe), and a LIBERO-10 scene
draws ~400k triangles per camera: the scanned objects (a basket of 66k, sauce bottles of 15-29k)
and the room are most of a step's time, and at 128² a camera cannot tell 66k triangles from 4k.
:class:`LeanMeshes` is an XML processor that points every mesh drawn only for the eye (no
collision, no mass) at a simplified copy of it with about ``max_faces`` triangles (a mesh that
will not go under twice that is drawn as it is); the meshes the physics reads are never touched,
so the same actions give the same states.

A simplified copy is made once per (mesh file, scale, cap) and kept in a cache folder as MuJoCo's
binary ``.msh``: vertices in the asset's own frame (the compiler re-centres them as it does the
original), one texture coordinate per vertex.
"""

from __future__ import annotations

import hashlib
import os
import struct
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

from crt_bridge.sim.gl import configure_gl

# Bump when the simplification changes, so that old copies are not reused.
ALGORITHM = 4
DEFAULT_MAX_FACES = 4000


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "crt-bridge" / "lean-meshes"


class LeanMeshes:
    """``process(xml) -> xml``: the model with its visual-only meshes over ``max_faces`` triangles
    replaced by simplified copies (made on first use, then read from ``cache_dir``)."""

    def __init__(self, max_faces: int = DEFAULT_MAX_FACES, cache_dir: Path | None = None):
        if max_faces < 4:
            raise ValueError(f"max_faces must be at least 4, got {max_faces}")
        self.max_faces = max_faces
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        # (file, scale) -> the simplified copy's path, or None where the original is drawn.
        self._copies: dict[tuple[str, str], Path | None] = {}

    def __call__(self, xml: str) -> str:
        root = ET.fromstring(xml)
        return ET.tostring(root, encoding="unicode") if self.apply(root) else xml

    def apply(self, root: ET.Element) -> bool:
        """Rewrites the model ``root`` in place (for a processor that edits the tree anyway);
        returns whether any mesh was replaced."""
        asset = root.find("asset")
        if asset is None:
            return False
        visual_only = _visual_only_meshes(root)
        changed = False
        for mesh in asset.iter("mesh"):
            name, file = mesh.get("name"), mesh.get("file")
            if name not in visual_only or file is None or mesh.get("vertex") is not None:
                continue
            if set(mesh.keys()) - {"name", "file", "scale"}:
                continue  # refpos, refquat, smoothnormal, ...: not what the copy reproduces
            copy = self._copy(_resolve(file, root), mesh.get("scale", "1 1 1"))
            if copy is not None:
                mesh.set("file", str(copy))
                mesh.attrib.pop("scale", None)  # the copy's vertices are already scaled
                changed = True
        return changed

    def _copy(self, file: str, scale: str) -> Path | None:
        key = (file, scale)
        if key not in self._copies:
            self._copies[key] = self._make_copy(file, scale)
        return self._copies[key]

    def _make_copy(self, file: str, scale: str) -> Path | None:
        source = Path(file)
        digest = hashlib.sha256(source.read_bytes()).hexdigest()[:16]
        tag = hashlib.sha256(f"{digest} {scale} {self.max_faces} {ALGORITHM}".encode()).hexdigest()[:16]
        path = self.cache_dir / f"{source.stem}-{tag}.msh"
        kept = self.cache_dir / f"{source.stem}-{tag}.original"  # marker: draw this mesh as it is
        if path.is_file():
            return path
        if kept.is_file():
            return None
        mesh = _asset_mesh(file, scale)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        lean = simplify(mesh, self.max_faces) if len(mesh.faces) > self.max_faces else None
        if lean is None or len(lean.faces) > 2 * self.max_faces:
            # Small already, or it will not simplify (boundaries everywhere, as a room's walls
            # are): the original is drawn.
            kept.touch()
            return None
        partial = path.with_suffix(f".{os.getpid()}.part")  # another process may be making it too
        write_msh(partial, lean)
        partial.replace(path)
        return path


def _visual_only_meshes(root: ET.Element) -> set[str]:
    """Names of meshes every geom of which is for the eye only: in group 1 (robosuite's visual
    group, outside the model's inertia group range), with no collision (contype = conaffinity = 0)."""
    used: dict[str, bool] = {}
    for geom in root.iter("geom"):
        mesh = geom.get("mesh")
        if mesh is None:
            continue
        visual = geom.get("group") == "1" and geom.get("contype") == "0" and geom.get("conaffinity") == "0"
        used[mesh] = used.get(mesh, True) and visual
    compiler = root.find("compiler")
    inertia_groups = (compiler.get("inertiagrouprange") if compiler is not None else None) or "0 5"
    low, high = (int(v) for v in inertia_groups.split())
    if low <= 1 <= high:
        return set()  # group-1 geoms carry mass in this model: simplifying them would change it
    return {mesh for mesh, visual in used.items() if visual}


def _resolve(file: str, root: ET.Element) -> str:
    if os.path.isabs(file):
        return file
    compiler = root.find("compiler")
    meshdir = (compiler.get("meshdir") if compiler is not None else None) or ""
    return os.path.join(meshdir, file)


class Mesh(NamedTuple):
    """A triangle mesh: vertices (n, 3), faces (m, 3), normals and texture coordinates (or None).
    As read (:func:`_asset_mesh`) those two are per corner, (m, 3, 3) and (m, 3, 2); after
    :func:`simplify`, and as :func:`write_msh` takes them, per vertex, (n, 3) and (n, 2)."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    texcoords: np.ndarray | None


def _asset_mesh(file: str, scale: str) -> Mesh:
    """The mesh as MuJoCo reads it (any format it reads), scaled, in the asset's own frame."""
    configure_gl()  # mujoco's first import fixes its GL backend for the process (crt_bridge.sim.gl)
    import mujoco

    spec = (f'<mujoco><asset><mesh name="m" file="{file}" scale="{scale}"/></asset>'
            '<worldbody><geom type="mesh" mesh="m"/></worldbody></mujoco>')
    model = mujoco.MjModel.from_xml_string(spec)
    # The compiler moved the vertices into the mesh's inertial frame: move them back.
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.mesh_quat[0])
    rotation = rotation.reshape(3, 3)
    vertices = model.mesh_vert[: model.mesh_vertnum[0]].astype(np.float64) @ rotation.T + model.mesh_pos[0]
    nfaces = model.mesh_facenum[0]
    faces = model.mesh_face[:nfaces].astype(np.int64)
    normals = model.mesh_normal[: model.mesh_normalnum[0]].astype(np.float64)[model.mesh_facenormal[:nfaces]]
    texcoords = None
    if model.mesh_texcoordnum[0] > 0:
        texcoords = model.mesh_texcoord[: model.mesh_texcoordnum[0]].astype(np.float64)[
            model.mesh_facetexcoord[:nfaces]]
    return Mesh(vertices, faces, normals @ rotation.T, texcoords)


def simplify(mesh: Mesh, max_faces: int) -> Mesh:
    """Quadric edge-collapse down to ``max_faces`` triangles (about: where an edge cannot collapse,
    more), one normal and texture coordinate per vertex.

    Scanned meshes are often triangle soups (every corner its own vertex), which no edge collapse
    can simplify: corners are first welded by position and texture coordinate. A kept vertex keeps
    the normal of a corner that was at it."""
    import fast_simplification

    # Corners are welded where both position and texture coordinate agree: a texture seam stays
    # two vertices, so that no triangle ends up spanning two charts of the texture.
    corners = np.round(mesh.vertices[mesh.faces].reshape(-1, 3), 7)
    if mesh.texcoords is not None:
        corners = np.concatenate([corners, np.round(mesh.texcoords.reshape(-1, 2), 6)], axis=1)
    keys, index = np.unique(corners, axis=0, return_inverse=True)
    welded = keys[:, :3]
    faces = index.reshape(-1, 3)
    # Triangles of no area (a sphere's poles, a scan's slivers) only mislead the collapse.
    a, b, c = (welded[faces[:, k]] for k in range(3))
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    keep = area > 1e-12
    faces = faces[keep]
    corner = {"normals": mesh.normals[keep]}
    if mesh.texcoords is not None:
        corner["texcoords"] = mesh.texcoords[keep]
    points = welded.astype(np.float32)
    if len(faces) > max_faces:
        _, _, collapses = fast_simplification.simplify(points, faces, target_count=max_faces, return_collapses=True)
        out_vertices, out_faces, mapping = fast_simplification.replay_simplification(points, faces, collapses)
    else:
        out_vertices, out_faces, mapping = points, faces, np.arange(len(welded))
    # Each welded vertex's attributes (from any corner at it); each kept vertex takes those of the
    # nearest welded vertex merged into it (itself, where it survived).
    distance = np.linalg.norm(welded - np.asarray(out_vertices, np.float64)[mapping], axis=1)
    order = np.argsort(-distance)  # the nearest written last
    kept = {}
    for name, values in corner.items():
        per_welded = np.zeros((len(welded), values.shape[-1]))
        per_welded[faces.reshape(-1)] = values.reshape(-1, values.shape[-1])
        kept[name] = np.zeros((len(out_vertices), values.shape[-1]))
        kept[name][mapping[order]] = per_welded[order]
    return Mesh(np.asarray(out_vertices, np.float64), np.asarray(out_faces, np.int64), kept["normals"],
                kept.get("texcoords"))


def write_msh(path: Path, mesh: Mesh) -> None:
    """MuJoCo's binary mesh, for a mesh with one normal and texture coordinate per vertex: counts of
    vertices, normals, texture coordinates and faces, then float32 vertices, normals and texture
    coordinates, then int32 faces."""
    n = len(mesh.vertices)
    if len(mesh.normals) != n or (mesh.texcoords is not None and len(mesh.texcoords) != n):
        raise ValueError("write_msh takes one normal and texture coordinate per vertex")
    with open(path, "wb") as out:
        out.write(struct.pack("<4i", n, n, 0 if mesh.texcoords is None else n, len(mesh.faces)))
        out.write(np.asarray(mesh.vertices, "<f4").tobytes())
        out.write(np.asarray(mesh.normals, "<f4").tobytes())
        if mesh.texcoords is not None:
            out.write(np.asarray(mesh.texcoords, "<f4").tobytes())
        out.write(np.asarray(mesh.faces, "<i4").tobytes())
