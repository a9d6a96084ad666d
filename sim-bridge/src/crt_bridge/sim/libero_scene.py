"""The privileged scene of a LIBERO-10 task: what its scripted expert reads, as one flat vector.

A policy sees pixels and the 9-float proprio state; the scripted experts
(:mod:`crt_bridge.sim.libero_expert`) see the scene itself, read from the simulator:

- **Entities**: the task's BDDL ``obj_of_interest``, every argument of its ``goal`` predicates,
  then every other object and fixture (what the hand must not run into; not the table), in that
  order, each once (objects, fixtures, and regions, which are MuJoCo sites).
  Each gives 13 floats: position (3), quaternion (4, x y z w, as the eef's), and the world
  axis-aligned box it occupies, low corner (3) then high corner (3). A body's box bounds its
  collision geoms (its subtree's); a region's is the box LIBERO's own ``In`` check tests.
- **Joints**: every joint of the fixtures among the entities (a cabinet's drawers, a microwave's
  door, a stove's knob), in :data:`FIXTURE_JOINTS` order. Each gives 14 floats: its position
  (qpos), its type (MuJoCo's: 2 slide, 3 hinge), its world anchor (3) and axis (3), and the world
  box of the body it moves (the drawer, the door, the knob), low corner (3) then high (3).

The layout comes from the BDDL file alone (LIBERO's own parser; no simulator), so a bus node can
read a frame's vector without building the scene. :meth:`SceneLayout.check` holds it against a
live environment. ``LiberoSim(privileged_state=True)`` (``crt-sim --privileged-state``) appends
the vector to the frame's state, after the 9 proprio floats.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cache

import numpy as np

# The joints of each articulated fixture category LIBERO-10 uses, by suffix of ``<fixture>_``.
FIXTURE_JOINTS = {
    "white_cabinet": ("top_level", "middle_level", "bottom_level"),
    "microwave": ("microjoint",),
    "flat_stove": ("button",),
}
ENTITY_LEN = 13
JOINT_LEN = 14
SLIDE, HINGE = 2, 3  # mujoco.mjtJoint
PROPRIO_LEN = 9  # eef position (3), eef quaternion (4, x y z w), gripper joints (2)


class SceneLayoutError(ValueError):
    """A privileged vector or an environment that does not match the task's layout."""


@dataclass(frozen=True)
class Pose:
    pos: np.ndarray
    quat: np.ndarray  # x y z w
    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


@dataclass(frozen=True)
class Joint:
    qpos: float
    type: int
    anchor: np.ndarray
    axis: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2


@dataclass(frozen=True)
class Scene:
    """One frame's state, proprio and privileged, by name."""

    eef_pos: np.ndarray
    eef_quat: np.ndarray  # x y z w
    gripper: np.ndarray  # the two finger joints; their difference is the opening
    entities: dict[str, Pose]
    joints: dict[str, Joint]

    @property
    def opening(self) -> float:
        return float(self.gripper[0] - self.gripper[1])


@dataclass(frozen=True)
class SceneLayout:
    task: str
    entities: tuple[str, ...]
    joints: tuple[str, ...]
    goal: tuple[tuple[str, ...], ...]
    # Category of every object and fixture the BDDL declares (e.g. "moka_pot_2" -> "moka_pot").
    categories: dict

    @property
    def length(self) -> int:
        return ENTITY_LEN * len(self.entities) + JOINT_LEN * len(self.joints)

    def parse(self, state) -> Scene:
        """The Scene of a frame's state: 9 proprio floats, then this layout's vector."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (PROPRIO_LEN + self.length,):
            raise SceneLayoutError(
                f"{self.task}: the expert needs the {PROPRIO_LEN} proprio floats and the {self.length}-float "
                f"privileged scene ({PROPRIO_LEN + self.length} in all), got {state.shape[0]}: "
                "run crt-sim with --privileged-state"
            )
        at = PROPRIO_LEN
        entities = {}
        for name in self.entities:
            v = state[at : at + ENTITY_LEN]
            entities[name] = Pose(v[0:3], v[3:7], v[7:10], v[10:13])
            at += ENTITY_LEN
        joints = {}
        for name in self.joints:
            v = state[at : at + JOINT_LEN]
            joints[name] = Joint(float(v[0]), int(round(v[1])), v[2:5], v[5:8], v[8:11], v[11:14])
            at += JOINT_LEN
        return Scene(state[0:3], state[3:7], state[7:9], entities, joints)

    def check(self, env) -> None:
        """Raises :class:`SceneLayoutError` unless ``env`` (robosuite's LIBERO env) has every
        entity and joint of this layout, and no fixture among the entities has another joint."""
        for name in self.entities:
            if env.get_object(name) is None:
                raise SceneLayoutError(f"{self.task}: the scene has no object, fixture or region {name!r}")
        for name in self.entities:
            if name in env.fixtures_dict:
                joints = tuple(env.get_object(name).joints)
                if joints != tuple(j for j in self.joints if j.startswith(f"{name}_")):
                    raise SceneLayoutError(f"{self.task}: fixture {name} has joints {joints}; the layout says "
                                           f"{self.joints} (FIXTURE_JOINTS is out of date)")  # fmt: skip


@cache
def layout_for(task: str) -> SceneLayout:
    """The layout of ``libero_10/<i>`` (or another suite's ``<suite>/<i>``), from its BDDL file."""
    from libero.libero import get_libero_path
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    from crt_bridge.sim.libero import load_suite

    suite_name, _, index = task.partition("/")
    suite = load_suite(suite_name)
    bddl_task = suite.get_task(int(index))
    problem = robosuite_parse_problem(
        os.path.join(get_libero_path("bddl_files"), bddl_task.problem_folder, bddl_task.bddl_file)
    )
    goal = tuple(tuple(predicate) for predicate in problem["goal_state"])
    categories = {}
    for kind in ("objects", "fixtures"):
        for category, instances in problem[kind].items():
            categories.update({instance: category for instance in instances})
    others = [name for name, category in categories.items() if not category.endswith("_table")]
    names = list(problem["obj_of_interest"]) + [arg for predicate in goal for arg in predicate[1:]] + others
    entities = tuple(dict.fromkeys(names))
    joints = tuple(
        f"{name}_{suffix}"
        for name in entities
        for suffix in FIXTURE_JOINTS.get(categories.get(name, ""), ())
    )
    return SceneLayout(task, entities, joints, goal, categories)


class SceneReader:
    """Reads a layout's vector from a live env (robosuite's LIBERO env, ``OffScreenRenderEnv.env``).
    Made again after every hard reset: the model, and so its ids, are new."""

    def __init__(self, env, layout: SceneLayout):
        layout.check(env)
        self.env, self.layout = env, layout
        model = env.sim.model._model
        self._bodies: dict[str, tuple[int, np.ndarray]] = {}
        for name in layout.entities:
            if name in env.object_sites_dict:
                continue
            root = env.obj_body_id[name]
            self._bodies[name] = (root, _subtree_collision_geoms(model, root))
        self._joints = []
        for name in layout.joints:
            joint = model.joint(name)
            body = int(joint.bodyid[0])
            self._joints.append((joint.id, _subtree_collision_geoms(model, body)))

    def vector(self) -> np.ndarray:
        from robosuite.utils.transform_utils import mat2quat

        data = self.env.sim.data._data
        model = self.env.sim.model._model
        parts = []
        for name in self.layout.entities:
            if name in self._bodies:
                root, geoms = self._bodies[name]
                wxyz = data.xquat[root]
                quat = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])
                lo, hi = _box(model, data, geoms, data.xpos[root])
                parts += [data.xpos[root], quat, lo, hi]
            else:
                site = model.site(name).id
                pos, mat = data.site_xpos[site], data.site_xmat[site].reshape(3, 3)
                # LIBERO's In check (SiteObject.in_box): pos +- |mat @ size|, 1 cm more below.
                half = np.abs(mat @ np.asarray(self.env.object_sites_dict[name].size, dtype=np.float64))
                parts += [pos, mat2quat(mat), pos - half - [0, 0, 0.01], pos + half]
        for joint, geoms in self._joints:
            lo, hi = _box(model, data, geoms, data.xanchor[joint])
            parts += [[data.qpos[model.jnt_qposadr[joint]], model.jnt_type[joint]], data.xanchor[joint],
                      data.xaxis[joint], lo, hi]  # fmt: skip
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])


def _subtree_collision_geoms(model, root: int) -> np.ndarray:
    """The geoms that collide (contype or conaffinity set) of ``root`` and every body under it."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[root] = True
    for body in range(root + 1, model.nbody):  # MuJoCo numbers a body after its parent
        inside[body] = inside[model.body_parentid[body]]
    geoms = np.flatnonzero(inside[model.geom_bodyid] & ((model.geom_contype | model.geom_conaffinity) > 0))
    return geoms


def _box(model, data, geoms: np.ndarray, fallback) -> tuple[np.ndarray, np.ndarray]:
    if len(geoms) == 0:
        point = np.asarray(fallback if fallback is not None else np.zeros(3))
        return point.copy(), point.copy()
    local = model.geom_aabb[geoms]  # (n, 6): centre, half-size in the geom's frame
    mats = data.geom_xmat[geoms].reshape(-1, 3, 3)
    centres = data.geom_xpos[geoms] + np.einsum("nij,nj->ni", mats, local[:, :3])
    halves = np.einsum("nij,nj->ni", np.abs(mats), local[:, 3:])
    return (centres - halves).min(axis=0), (centres + halves).max(axis=0)
