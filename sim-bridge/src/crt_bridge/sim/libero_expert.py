"""Scripted experts for LIBERO-10, driven by the simulator's privileged scene.

Each task's expert is composed from its BDDL goal (:func:`plan`): ``(Turnon X)`` turns a knob,
``(In O R)`` / ``(On O T)`` picks ``O`` and places it in region ``R`` or on object ``T``,
``(Close X)`` pushes a drawer or a door shut; knobs first, then the objects in the goal's order,
closing last (a drawer or a door shut on the object to be put inside would have to be opened
again). Goals that already hold when the plan is made (a stove already on) get no skill.

A skill is a small state machine written as a generator: it reads the latest
:class:`~crt_bridge.sim.libero_scene.Scene` from the :class:`Expert` and yields one action per
step; skills compose with ``yield from``. The skills: move-to (with an approach offset, and "as
near as it gets" when blocked), grasp (retried when the object did not come up), lift, carry
(above everything in the scene), place over, into or through a target (:data:`PLACES`), release,
push a drawer or a door shut, turn a knob (:func:`push_joint`). How each object is held is a
table (:data:`GRIPS`). Nothing is random: the same scene sequence gives the same actions.

Actions are robosuite's OSC_POSE deltas as LIBERO ships the controller (``osc_pose.json``): a
position delta in [-1, 1] scaled to +-5 cm, an axis-angle rotation delta (world frame) scaled to
+-0.5 rad, and the gripper, -1 open, +1 close.

    python -m crt_bridge.sim.libero_expert --tasks 0,1 --init-states 0-49 --out results.json

runs each task from LIBERO's own init states, physics only (no renderer), with the suite's success
check and a step cap, and writes per-task success k/n with a Wilson 95 % interval.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from crt_bridge.eval.stats import wilson
from crt_bridge.sim.libero_scene import Scene, SceneLayout, layout_for

# OSC_POSE's output scaling (robosuite's controllers/config/osc_pose.json): a position action of 1
# asks for 5 cm, a rotation action of 1 for 0.5 rad.
ROT_SCALE = 0.5
OPEN, CLOSE = -1.0, 1.0
# The gripper pointing down at yaw 0, as LIBERO's robots start: fingers close along world y.
DOWN = np.diag([1.0, -1.0, -1.0])
# LeRobot's LIBERO env caps libero_10 episodes at 520 steps (lerobot/envs/libero.py,
# TASK_SUITE_MAX_STEPS: "longest training demo has 505 steps"); LiberoSim's default is the same.
MAX_STEPS = 520
SETTLE_STEPS = 8


def _rotation(vector) -> np.ndarray:
    """The rotation matrix of a rotation vector (Rodrigues)."""
    vector = np.asarray(vector, dtype=np.float64)
    angle = float(np.linalg.norm(vector))
    if angle < 1e-9:
        return np.eye(3)
    k = vector / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * cross + (1 - math.cos(angle)) * cross @ cross


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_to_mat(quat) -> np.ndarray:
    """x y z w -> 3x3."""
    x, y, z, w = quat
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_vector(mat: np.ndarray) -> np.ndarray:
    """The axis-angle vector (axis times angle, angle in [0, pi]) of a rotation matrix."""
    cos = np.clip((np.trace(mat) - 1) / 2, -1.0, 1.0)
    angle = math.acos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    if angle > math.pi - 1e-3:
        # Near a half turn the antisymmetric part vanishes: the axis is the largest column of R + I.
        m = (mat + np.eye(3)) / 2
        axis = m[:, int(np.argmax(np.diag(m)))]
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1]]) / (2 * math.sin(angle))
    return axis * angle


def yaw_of(quat) -> float:
    """The heading of an object's local x axis in the world's xy plane."""
    mat = quat_to_mat(quat)
    return math.atan2(mat[1, 0], mat[0, 0])


# The gripper's yaw stays within this of the yaw LIBERO's robot starts at (0): past it the wrist
# (the Panda's last joint) runs into its limit.
MAX_YAW = 2.0


def nearest_grip_yaw(target: float, current: float) -> float:
    """``target + k pi`` (a parallel gripper is the same both ways) nearest ``current``, within
    :data:`MAX_YAW` of 0."""
    candidates = [target + k * math.pi for k in range(-3, 4)]
    allowed = [c for c in candidates if abs(c) <= MAX_YAW] or [min(candidates, key=abs)]
    return min(allowed, key=lambda c: abs(c - current))


# How to grasp each object category (the suffix-less BDDL category), with the gripper pointing down:
# - "center": over the box's centre; "local": over ``point`` (x, y) of the object's own frame (a
#   mug's rim, opposite its handle); "rim": over the rim of a round container, ``radius`` from its
#   centre, fingers across the wall. Where the hand is free, :func:`choose_grasp` picks a can's
#   yaw, the point along a box's length and the side of a rim that keep the hand off the others.
# ``yaw``: fingers' direction is the object's local y turned by ``yaw`` (None: the gripper keeps
#   its yaw; "rim" sets its own). ``depth``: the fingertips this far below the object's top (m);
#   ``clearance``: no lower than this above its bottom.
@dataclass(frozen=True)
class Grip:
    mode: str = "center"
    yaw: float | None = None
    depth: float = 0.03
    clearance: float = 0.012
    point: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0


GRIPS = {
    "alphabet_soup": Grip(depth=0.035),
    "tomato_sauce": Grip(depth=0.035),
    "cream_cheese": Grip(yaw=0.0, depth=0.012, clearance=0.006),
    "butter": Grip(yaw=0.0, depth=0.012, clearance=0.006),
    "chocolate_pudding": Grip(yaw=-math.pi / 2, depth=0.025),
    "ketchup": Grip(depth=0.04),
    "milk": Grip(depth=0.04),
    "orange_juice": Grip(depth=0.04),
    # Stands on its spine's edge, 2 cm thick along its local x: fingers across the thickness.
    "black_book": Grip(yaw=-math.pi / 2, depth=0.03),
    # Mugs are wider than the open gripper: the rim opposite the handle (the handle on local -x
    # for the porcelain mug, +x for the white-and-yellow one), fingers across the wall.
    "porcelain_mug": Grip(mode="local", point=(0.057, 0.0), yaw=-math.pi / 2, depth=0.025),
    "white_yellow_mug": Grip(mode="local", point=(-0.061, 0.0), yaw=-math.pi / 2, depth=0.025),
    "akita_black_bowl": Grip(mode="rim", radius=0.046, depth=0.02),
    # Across the body's 6.8 cm, below the lid (the handle and spout are on its local y).
    "moka_pot": Grip(yaw=-math.pi / 2, depth=0.045),
}
# Where the target decides the grasp: into the microwave by the handle (handle low, fingers
# across it), so that the hand stays outside below the opening's top while the mug goes in.
GRIPS_FOR_TARGET = {
    ("white_yellow_mug", "microwave/heating_region"): Grip(mode="local", point=(0.062, 0.0), yaw=0.0, depth=0.07),
}


# How to let an object go over each kind of target (a target's kind: an object's category, or
# ``<fixture category>/<region>`` for a region).
# - "drop": the object's bottom ``height`` above the target's top, then open;
# - "lower": into the target (a compartment, a drawer) until the object's bottom is ``height``
#   above the target's bottom, or it stops, then open.
# ``yaw``: the object's yaw (its local x) at release, mod pi; None: as it is carried.
@dataclass(frozen=True)
class Place:
    mode: str = "drop"
    height: float = 0.02
    yaw: float | None = None
    # Objects sharing the target are spread along this world xy vector, centred on it.
    spread: tuple[float, float] = (0.0, 0.0)
    # "insert": the open side of the target, in its own frame, and how far in front of it to line up.
    entry: tuple[float, float] = (0.0, -1.0)
    entry_distance: float = 0.15
    # A region inside a drawer: aim at the middle of the part pulled out (the rest is under the
    # cabinet), not at the region's centre.
    drawer: bool = False
    # "drop": the fingertips no lower than this above the target's top (None: no bound), which
    # keeps the hand (its underside ~2 cm above the fingertips) off a basket's rim.
    fingertips_over: float | None = None
    # Where the object goes from the target's origin, in the frame of the target's owner (the
    # fixture a region belongs to; a region's own frame may be flipped), m.
    offset: tuple[float, float] = (0.0, 0.0)
    # "drop" and "lower": how near (m) the hand must be over the release point before the object
    # goes down. None: 1.5 cm for a drop, 3 mm for a compartment or a drawer.
    line_up: float | None = None


PLACES = {
    # Into the basket as low as the hand clears its rim (a can dropped from high up rolls), two
    # objects side by side in y (the second dropped on the first rolls out over the rim).
    "basket/contain_region": Place(height=-0.06, fingertips_over=-0.01, spread=(0.0, 0.065)),
    "plate": Place(height=0.01),
    # Two moka pots side by side across their handles (the region is 15 cm square).
    "flat_stove/cook_region": Place(height=0.01, spread=(0.085, 0.0)),
    # The drawer's open part; lowered onto its floor.
    "white_cabinet/bottom_region": Place(mode="lower", height=0.015, drawer=True),
    # Through the door (the microwave opens toward its -y), onto its floor.
    "microwave/heating_region": Place(mode="insert", height=0.015, entry=(0.0, -1.0)),
    # The book's thickness along x. The compartment's walls (the caddy's collision boxes) leave
    # 12.9 cm in y for the book's ~12.2, their middle 3.1 mm off the region's origin; in x the
    # book, hanging from its top edge, went in reliably aimed 4 mm toward the back wall (tried on
    # init states 0-27: aimed at the region's origin it caught on a wall in 4 of the first 20).
    # In the caddy's frame, turned half a turn about z from the world's.
    "desk_caddy/back_contain_region": Place(mode="lower", height=0.03, yaw=0.0, offset=(0.004, 0.0031)),
}


class Expert:
    """The scripted expert of one LIBERO task for one episode: ``act(state) -> action``.

    ``state``: the frame's state, the 9 proprio floats then the privileged scene of the task's
    :class:`~crt_bridge.sim.libero_scene.SceneLayout`."""

    def __init__(self, layout: SceneLayout):
        self.layout = layout
        self.scene: Scene | None = None
        self.phase = "start"
        self.steps = 0
        self._skills: Iterator[np.ndarray] | None = None
        self._hold: np.ndarray | None = None
        self._gripper = OPEN
        # The lean the skill in progress wants (a rotation vector, world frame); None: pointing down.
        self.tilt: np.ndarray | None = None

    def act(self, state) -> np.ndarray:
        self.scene = self.layout.parse(state)
        if self._skills is None:
            self._skills = self._run(plan(self.layout, self.scene))
        self.steps += 1
        try:
            return next(self._skills)
        except StopIteration:
            self._skills = iter(())
            return self.hold()

    def _run(self, skills: list[Callable[[Expert], Iterator[np.ndarray]]]) -> Iterator[np.ndarray]:
        # LIBERO's init states leave objects a little above where they rest: let them settle (as
        # LeRobot's LIBERO env does with 10 no-op steps) before aiming at them.
        self.phase = "settle"
        yield from self.wait(SETTLE_STEPS)
        for skill in skills:
            yield from skill(self)
        while True:
            yield self.hold()

    def waiting(self, state) -> np.ndarray:
        """The action for a frame while the expert waits, its skill not advanced: the hand held where
        the skill aims, the gripper as last commanded. A collector that holds the gripper command
        back (``crt-vla-collect --gripper-lag``) labels the held frames with this; stepping the
        skill instead would count them as its own (a grip ends when the fingers stop)."""
        self.scene = self.layout.parse(state)
        return self.hold()

    # -- the controller ------------------------------------------------------------------------
    def toward(self, target, *, yaw: float | None = None, gripper: float | None = None,
               gain: float = 10.0, speed: float = 1.0, tilt: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """One step toward ``target`` (world xyz of the fingertips' centre) with the gripper down at
        ``yaw`` (None: the yaw it has), then turned by ``tilt`` (a rotation vector, world frame: the
        fingers leaning into a push). The position action is ``gain`` times the error in m (10:
        half the error asked for each step), capped at ``speed`` (1 = 5 cm a step)."""
        scene = self.scene
        target = np.asarray(target, dtype=np.float64)
        self._hold = target
        if gripper is not None:
            self._gripper = gripper
        position = np.clip(gain * (target - scene.eef_pos), -speed, speed)
        current = quat_to_mat(scene.eef_quat)
        if yaw is None:
            yaw = self.gripper_yaw()
        goal = rot_z(yaw) @ DOWN
        tilt = self.tilt if tilt is None else tilt
        if tilt is not None:
            goal = _rotation(tilt) @ goal
        rotation = rotation_vector(goal @ current.T)
        rotation = np.clip(rotation / ROT_SCALE * 2.0, -1.0, 1.0)
        return np.concatenate([position, rotation, [self._gripper]]).astype(np.float32)

    def gripper_yaw(self) -> float:
        """The gripper's yaw: the heading of its x axis (down-pointing gripper)."""
        mat = quat_to_mat(self.scene.eef_quat)
        return math.atan2(mat[1, 0], mat[0, 0])

    def hold(self) -> np.ndarray:
        target = self._hold if self._hold is not None else self.scene.eef_pos
        return self.toward(target)

    # -- skills --------------------------------------------------------------------------------
    def move_to(self, target: Callable[[Scene], np.ndarray], *, yaw: Callable[[Scene], float] | None = None,
                gripper: float | None = None, tol: float = 0.01, max_steps: int = 80,
                speed: float = 1.0, tilt: np.ndarray | None = None) -> Iterator[np.ndarray]:  # fmt: skip
        """Moves the fingertips to ``target(scene)`` (re-read every step) until within ``tol`` m
        and within 5° of the yaw; gives up after ``max_steps``. Returns whether it arrived."""
        trail: list[np.ndarray] = []
        for _ in range(max_steps):
            goal = np.asarray(target(self.scene))
            goal_yaw = yaw(self.scene) if yaw is not None else None
            distance = np.linalg.norm(goal - self.scene.eef_pos)
            aligned = goal_yaw is None or abs(_wrap(goal_yaw - self.gripper_yaw())) < math.radians(5)
            if distance < tol and aligned:
                return True
            # Blocked short of the goal (an object, the table): as near as it gets.
            trail.append(self.scene.eef_pos.copy())
            if len(trail) > 6 and distance < 3 * tol and aligned and np.linalg.norm(trail[-1] - trail[-6]) < 0.002:
                return True
            yield self.toward(goal, yaw=goal_yaw, gripper=gripper, speed=speed, tilt=tilt)
        return False

    def grip(self, value: float, steps: int = 12) -> Iterator[np.ndarray]:
        """Closes (``CLOSE``) or opens (``OPEN``) the gripper where it is, for ``steps`` steps or
        until the fingers stop."""
        target = self.scene.eef_pos.copy() if self._hold is None else self._hold
        last = None
        for k in range(steps):
            yield self.toward(target, gripper=value)
            opening = self.scene.opening
            if k >= 4 and last is not None and abs(opening - last) < 5e-4:
                return
            last = opening

    def wait(self, steps: int) -> Iterator[np.ndarray]:
        for _ in range(steps):
            yield self.hold()


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _wrap_half(angle: float) -> float:
    """``angle`` mod pi, in [-pi/2, pi/2): the turn that lines up a two-way symmetric axis."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


# -- task composition ---------------------------------------------------------------------------
def plan(layout: SceneLayout, scene: Scene) -> list[Callable[[Expert], Iterator[np.ndarray]]]:
    """The skills for ``layout``'s goal, in order (see the module's docstring)."""
    turns, places, closes = [], [], []
    sharing: dict[str, list[str]] = {}
    for kind, *args in layout.goal:
        if kind in ("in", "on"):
            sharing.setdefault(args[1], []).append(args[0])
    for predicate in layout.goal:
        kind, *args = predicate
        if kind == "turnon":
            joint = joint_of(layout, scene, args[0])
            if scene.joints[joint].qpos < ON_AT[category(layout, args[0])]:
                turns.append(lambda expert, name=args[0]: turn_on(expert, name))
        elif kind in ("in", "on"):
            obj, target = args
            slot = (sharing[target].index(obj), len(sharing[target]))
            places.append(lambda expert, obj=obj, target=target, slot=slot: pick_and_place(expert, obj, target, slot))
        elif kind == "close":
            closes.append(lambda expert, name=args[0]: push_shut(expert, name))
        else:
            raise ValueError(f"{layout.task}: no skill for the goal predicate {predicate}")
    return turns + places + closes


def joint_of(layout: SceneLayout, scene: Scene, name: str) -> str:
    """The joint that opens, closes or turns ``name``: a fixture's only joint, or the one whose
    moving body holds the region ``name`` (a cabinet's drawer)."""
    owner = max((fixture for fixture in layout.categories if name == fixture or name.startswith(fixture + "_")),
                key=len)  # fmt: skip
    joints = [joint for joint in layout.joints if joint.startswith(owner + "_")]
    if len(joints) == 1:
        return joints[0]
    centre = scene.entities[name].pos
    boxes = {j: (scene.joints[j].lo - 0.01, scene.joints[j].hi + 0.01) for j in joints}
    inside = [j for j, (lo, hi) in boxes.items() if np.all(lo <= centre) and np.all(centre <= hi)]
    if len(inside) != 1:
        raise ValueError(f"{layout.task}: cannot tell which of {joints} moves {name}")
    return inside[0]


def owner_of(layout: SceneLayout, name: str) -> str:
    """The object or fixture ``name`` is (an object, a fixture) or belongs to (a region)."""
    if name in layout.categories:
        return name
    parents = [parent for parent in layout.categories if name.startswith(parent + "_")]
    return max(parents, key=len) if parents else name


def category(layout: SceneLayout, name: str) -> str:
    """An object's or fixture's category; a region's ``<its owner's category>/<region>``."""
    if name in layout.categories:
        return layout.categories[name]
    owner = owner_of(layout, name)
    if owner == name:
        return name
    return f"{layout.categories[owner]}/{name[len(owner) + 1:]}"


CARRY_CLEARANCE = 0.05  # the object's bottom this far above the highest thing it passes over
APPROACH = 0.08  # approach the grasp from this far above it


@dataclass(frozen=True)
class Grasp:
    """One grasp of an object, fixed in its frame so that it follows the object if it moves:
    where the fingertips close (an offset from the box's centre, or from the origin for "local" and
    "rim" grips, in the object's frame) and the gripper's yaw less the object's."""

    offset: tuple[float, float]
    yaw: float


# The hand seen from above, around the fingertips: 20 cm along the fingers, 6 cm across.
HAND_HALF_LENGTH, HAND_HALF_WIDTH = 0.10, 0.03


def choose_grasp(expert: Expert, obj: str, grip: Grip) -> Grasp:
    """The grasp of ``grip`` whose hand footprint runs into the fewest other things at the grasp's
    height: a can's yaw, where along a box's length, which side of a bowl's rim."""
    scene, pose = expert.scene, expert.scene.entities[obj]
    obj_yaw, current = yaw_of(pose.quat), expert.gripper_yaw()
    to_local = quat_to_mat(pose.quat)[:2, :2].T
    candidates: list[tuple[np.ndarray, float, float]] = []  # world offset, gripper yaw, preference
    if grip.mode == "local":
        world = quat_to_mat(pose.quat)[:2, :2] @ np.asarray(grip.point)
        candidates.append((world, nearest_grip_yaw(obj_yaw + grip.yaw, current), 0.0))
    elif grip.mode == "rim":
        toward = math.atan2(*(scene.eef_pos[:2] - pose.pos[:2])[::-1])
        for k in range(8):
            heading = toward + k * math.pi / 4
            radial = grip.radius * np.array([math.cos(heading), math.sin(heading)])
            candidates.append((radial, nearest_grip_yaw(heading - math.pi / 2, current), abs(_wrap(heading - toward))))
    elif grip.yaw is not None:
        yaw = nearest_grip_yaw(obj_yaw + grip.yaw, current)
        along = np.array([math.cos(yaw), math.sin(yaw)])  # across the fingers: the box's length
        reach = max(0.0, float(np.abs(along) @ (pose.size[:2] / 2)) - 0.01)
        for shift in (0.0, -0.01, 0.01, -0.02, 0.02, -0.03, 0.03):
            if abs(shift) <= reach:
                candidates.append((shift * along, yaw, abs(shift)))
    else:
        for k in range(12):
            yaw = current + _wrap_half(k * math.pi / 12)
            candidates.append((np.zeros(2), yaw, abs(_wrap_half(k * math.pi / 12))))
    base = pose.center[:2] if grip.mode == "center" else pose.pos[:2]
    height = max(pose.hi[2] - grip.depth, pose.lo[2] + grip.clearance)
    obstacles = [p for name, p in scene.entities.items()
                 if name != obj and "/" not in category(expert.layout, name) and p.hi[2] > height + 0.02]  # fmt: skip
    best = min(candidates, key=lambda c: (_hand_hits(base + c[0], c[1], obstacles), c[2]))
    return Grasp(tuple(float(v) for v in to_local @ best[0]), _wrap(best[1] - obj_yaw))


def _hand_hits(point: np.ndarray, yaw: float, obstacles: list) -> int:
    """How many of 33 points spread over the hand's footprint fall in an obstacle's box (+5 mm)."""
    fingers = np.array([math.sin(yaw), -math.cos(yaw)])
    across = np.array([math.cos(yaw), math.sin(yaw)])
    hits = 0
    for a in np.linspace(-HAND_HALF_LENGTH, HAND_HALF_LENGTH, 11):
        for b in (-HAND_HALF_WIDTH, 0.0, HAND_HALF_WIDTH):
            xy = point + a * fingers + b * across
            hits += any(np.all(xy > p.lo[:2] - 0.005) and np.all(xy < p.hi[:2] + 0.005) for p in obstacles)
    return hits


def grasp_point(expert: Expert, obj: str, grip: Grip, grasp: Grasp) -> tuple[np.ndarray, float]:
    """Where the fingertips close on ``obj`` for ``grasp`` now, and at which gripper yaw."""
    pose = expert.scene.entities[obj]
    base = pose.center.copy() if grip.mode == "center" else pose.pos.copy()
    point = base + quat_to_mat(pose.quat) @ np.array([*grasp.offset, 0.0]) * [1, 1, 0]
    point[2] = max(pose.hi[2] - grip.depth, pose.lo[2] + grip.clearance)
    return point, nearest_grip_yaw(yaw_of(pose.quat) + grasp.yaw, expert.gripper_yaw())


def pick(expert: Expert, obj: str, attempts: int = 3, grip: Grip | None = None) -> Iterator[np.ndarray]:
    """Approach above ``obj``, descend, grasp, lift; again (up to ``attempts``) if it did not come up."""
    grip = grip or GRIPS.get(category(expert.layout, obj), Grip())
    for _ in range(attempts):
        grasp = choose_grasp(expert, obj, grip)
        bottom = expert.scene.entities[obj].lo[2]
        yaw_fn = lambda s, g=grasp: grasp_point(expert, obj, grip, g)[1]  # noqa: E731
        point = lambda s, g=grasp: grasp_point(expert, obj, grip, g)[0]  # noqa: E731  (re-read: it may move)
        cruise = max(expert.scene.eef_pos[2], point(expert.scene)[2] + APPROACH)
        yield from expert.move_to(lambda s, p=point, z=cruise: np.array([*p(s)[:2], z]), yaw=yaw_fn, gripper=OPEN,
                                  tol=0.02)  # fmt: skip
        yield from expert.move_to(lambda s, p=point: p(s) + [0, 0, APPROACH], yaw=yaw_fn, gripper=OPEN, tol=0.01)
        yield from expert.move_to(point, yaw=yaw_fn, gripper=OPEN, tol=0.006, max_steps=60, speed=0.5)
        yield from expert.grip(CLOSE, steps=15)
        lift_to = expert.scene.eef_pos + [0, 0, 0.1]
        yield from expert.move_to(lambda s, p=lift_to: p, tol=0.02, max_steps=40, speed=0.6)
        if expert.scene.entities[obj].lo[2] > bottom + 0.04 and expert.scene.opening > 0.002:
            return True
        yield from expert.grip(OPEN, steps=8)
    return False


def place_point(expert: Expert, obj: str, target: str, rule: Place) -> np.ndarray:
    """Where the fingertips go to let ``obj`` go at ``target``: the object's origin over the
    target's in xy; its bottom a little above the target's top ("drop") or its bottom ("lower")."""
    scene = expert.scene
    held, goal = scene.entities[obj], scene.entities[target]
    # LIBERO's In and On test the object's origin against the target's: line those up.
    point = scene.eef_pos - held.pos
    point[:2] += goal.pos[:2]
    if rule.offset != (0.0, 0.0):
        owner = scene.entities[owner_of(expert.layout, target)]
        point[:2] += (quat_to_mat(owner.quat) @ np.array([*rule.offset, 0.0]))[:2]
    if rule.drawer:
        # The region spans the drawer's inside; the part pulled out of the cabinet runs from its
        # front (the region's low side along the slide) for the opening, less the cabinet's
        # front frame (1.7 cm). Its middle, not the region's; 1 cm nearer the front still, to keep
        # the hand off the handles of the drawers above.
        axis = scene.joints[joint_of(expert.layout, scene, target)].axis
        opening = max(-scene.joints[joint_of(expert.layout, scene, target)].qpos, 0.0)
        front = min(axis @ goal.lo, axis @ goal.hi)
        along = front + (opening - 0.017) / 2 - 0.01 - axis @ goal.pos
        point[:2] += axis[:2] * along
    hang = scene.eef_pos[2] - held.lo[2]  # fingertips above the object's bottom
    point[2] = (goal.hi[2] if rule.mode == "drop" else goal.lo[2]) + rule.height + hang
    if rule.mode == "drop" and rule.fingertips_over is not None:
        point[2] = max(point[2], goal.hi[2] + rule.fingertips_over)
    return point


def release_yaw(expert: Expert, obj: str, rule: Place) -> float | None:
    """The gripper yaw that turns the held ``obj`` to ``rule.yaw`` (mod pi), from where it is."""
    if rule.yaw is None:
        return None
    turn = _wrap_half(rule.yaw - yaw_of(expert.scene.entities[obj].quat))
    return expert.gripper_yaw() + turn


def pick_and_place(expert: Expert, obj: str, target: str, slot: tuple[int, int] = (0, 1)) -> Iterator[np.ndarray]:
    """Pick ``obj``, carry it above everything, place it at ``target`` (the ``slot[0]``-th of
    ``slot[1]`` objects sharing it, spread by the target's :class:`Place` rule), release, back off."""
    rule = PLACES.get(category(expert.layout, target), Place())
    shift = np.zeros(3)
    if slot[1] > 1:
        shift[:2] = np.asarray(rule.spread) * (slot[0] - (slot[1] - 1) / 2)
    expert.phase = f"pick {obj}"
    grip = GRIPS_FOR_TARGET.get((category(expert.layout, obj), category(expert.layout, target)))
    yield from pick(expert, obj, grip=grip)
    expert.phase = f"carry {obj} -> {target}"
    carry_z = max(pose.hi[2] for name, pose in expert.scene.entities.items() if name != obj) + CARRY_CLEARANCE
    hang = expert.scene.eef_pos[2] - expert.scene.entities[obj].lo[2]
    cruise = lambda s: max(carry_z + hang, s.eef_pos[2])  # noqa: E731
    yield from expert.move_to(lambda s: np.array([*s.eef_pos[:2], cruise(s)]), tol=0.02, max_steps=40)
    yaw = (lambda s: release_yaw(expert, obj, rule)) if rule.yaw is not None else None
    goal = lambda s: place_point(expert, obj, target, rule) + shift  # noqa: E731
    if rule.mode == "insert":
        # Through the container's open side: in front of it at the floor's height, then in.
        front = lambda s: goal(s) + _entry(expert, target, rule)  # noqa: E731
        yield from expert.move_to(lambda s: np.array([*front(s)[:2], cruise(s)]), yaw=yaw, tol=0.015, max_steps=120)
        yield from expert.move_to(front, yaw=yaw, tol=0.01, max_steps=60, speed=0.6)
        expert.phase = f"place {obj} -> {target}"
        yield from expert.move_to(goal, yaw=yaw, tol=0.01, max_steps=80, speed=0.4)
    else:
        # Into a compartment or a drawer the object must be lined up closely before it goes down.
        tol = rule.line_up if rule.line_up is not None else 0.015 if rule.mode == "drop" else 0.003
        yield from expert.move_to(lambda s: np.array([*goal(s)[:2], cruise(s)]), yaw=yaw, tol=tol, max_steps=120)
        expert.phase = f"place {obj} -> {target}"
        # On the way down the yaw keeps being corrected (a book fits its compartment with 2 mm to
        # spare), while the object stands as it did; a wall may tilt it in the hand, and chasing
        # the yaw of a tilted object would spin it: then the last yaw is held.
        if yaw is not None:
            yaw = _upright_yaw(expert, obj, yaw)
        yield from expert.move_to(goal, yaw=yaw, tol=0.01, max_steps=80, speed=0.5)
    yield from expert.grip(OPEN, steps=10)
    if rule.mode == "insert":
        out = expert.scene.eef_pos + _entry(expert, target, rule)
        yield from expert.move_to(lambda s: out, gripper=OPEN, tol=0.02, max_steps=40, speed=0.5)
    up = expert.scene.eef_pos + [0, 0, 0.08]
    yield from expert.move_to(lambda s: up, gripper=OPEN, tol=0.02, max_steps=30)


def _upright_yaw(expert: Expert, obj: str, yaw: Callable[[Scene], float]) -> Callable[[Scene], float]:
    """``yaw`` while ``obj`` stands within 10 degrees of how it stood at the start, else the last
    value it gave."""
    start = quat_to_mat(expert.scene.entities[obj].quat)
    held = [yaw(expert.scene)]

    def upright(scene: Scene) -> float:
        # Since the start: a turn about the vertical leaves [2, 2] at 1, a tilt by a makes it cos a.
        turned = quat_to_mat(scene.entities[obj].quat) @ start.T
        if turned[2, 2] > math.cos(math.radians(10)):
            held[0] = yaw(scene)
        return held[0]

    return upright


def _entry(expert: Expert, target: str, rule: Place) -> np.ndarray:
    """From inside ``target`` to in front of its open side (``rule.entry`` in the target's frame)."""
    direction = quat_to_mat(expert.scene.entities[target].quat) @ np.array([*rule.entry, 0.0])
    return direction * rule.entry_distance


# LIBERO's thresholds (libero/libero/envs/objects/articulated_objects.py): a cabinet drawer is
# closed at qpos > 0 ("default_close_ranges" [0.0, 0.005]), a microwave at qpos > -0.005
# ([-0.005, 0.0]); a flat stove is on at qpos >= 0.5 ("default_turnon_ranges" [0.5, 2.1]).
CLOSED_AT = {"white_cabinet": 0.0, "microwave": -0.005}
ON_AT = {"flat_stove": 0.5}
SLIDE_TILT = 0.5  # rad
PUSH_MARGIN = {"white_cabinet": 0.008, "microwave": 0.05, "flat_stove": 0.1}


def turn_on(expert: Expert, name: str) -> Iterator[np.ndarray]:
    kind = category(expert.layout, name)
    joint = joint_of(expert.layout, expert.scene, name)
    expert.phase = f"turn on {name}"
    yield from push_joint(expert, joint, ON_AT[kind] + PUSH_MARGIN[kind], knob=True)


def push_shut(expert: Expert, name: str) -> Iterator[np.ndarray]:
    owner = category(expert.layout, name).split("/")[0]
    joint = joint_of(expert.layout, expert.scene, name)
    expert.phase = f"close {name}"
    yield from push_joint(expert, joint, CLOSED_AT[owner] + PUSH_MARGIN[owner])


def push_joint(expert: Expert, name: str, goal: float, *, knob: bool = False,
               attempts: int = 2) -> Iterator[np.ndarray]:  # fmt: skip
    """Pushes the body that joint ``name`` moves until the joint's position reaches ``goal`` (up,
    toward the top of its range: a drawer or a door shut, a knob turned on), with the gripper
    closed: a slide along its axis, a hinge round its axis at a fixed radius from it."""
    from crt_bridge.sim.libero_scene import SLIDE

    for _ in range(attempts):
        joint = expert.scene.joints[name]
        if joint.qpos >= goal:
            return True
        safe_z = max(pose.hi[2] for pose in expert.scene.entities.values()) + 0.04
        yaw = tilt = None
        if joint.type == SLIDE:
            # The palm's thin side toward the push (fingers across the slide's axis), the fingers
            # leaning into it so that hand and arm stay back from what the drawer slides into.
            fingers = math.atan2(joint.axis[0], -joint.axis[1])
            yaw = nearest_grip_yaw(fingers - math.pi / 2, expert.gripper_yaw())
            lean = np.cross(joint.axis, [0.0, 0.0, 1.0])
            tilt = SLIDE_TILT * lean / max(np.linalg.norm(lean), 1e-9)
            contact, _ = _slide_contact(joint)
            ahead = lambda s, j=name: (  # noqa: E731
                _slide_contact(s.joints[j])[0] + s.joints[j].axis * (goal - s.joints[j].qpos + 0.01))
        else:
            radius, height = _hinge_grip(joint, knob)
            start = _hinge_angle(joint)
            if not knob:
                # The hand's long side along the door, its thin side against it.
                yaw = nearest_grip_yaw(_hinge_angle(joint) - math.pi / 2, expert.gripper_yaw())
            contact = _hinge_contact(joint, start, radius, height, 0.0)
            ahead = lambda s, j=name, r=radius, h=height, a=start, q=joint.qpos: _hinge_contact(  # noqa: E731
                s.joints[j], a + _spin(s.joints[j]) * (s.joints[j].qpos - q), r, h, 1.0)
        expert.tilt = tilt
        yaw_fn = (lambda s, y=yaw: y) if yaw is not None else None
        yield from expert.move_to(lambda s, c=contact, z=safe_z: np.array([*c[:2], max(z, s.eef_pos[2])]), yaw=yaw_fn,
                                  gripper=CLOSE, tol=0.02, max_steps=100, tilt=tilt)  # fmt: skip
        yield from expert.move_to(lambda s, c=contact: c, yaw=yaw_fn, gripper=CLOSE, tol=0.01, max_steps=60, speed=0.6,
                                  tilt=tilt)  # fmt: skip
        trail = []
        for _ in range(160):
            if expert.scene.joints[name].qpos >= goal:
                break
            trail.append(expert.scene.joints[name].qpos)
            if len(trail) > 25 and trail[-1] - trail[-25] < 1e-3:
                break  # stuck
            yield expert.toward(ahead(expert.scene), yaw=yaw, gripper=CLOSE, speed=1.0, tilt=tilt)
        back = expert.scene.eef_pos + [0, 0, 0.06]
        if joint.type == SLIDE:
            back = back - 0.04 * expert.scene.joints[name].axis
        yield from expert.move_to(lambda s, p=back: p, gripper=CLOSE, tol=0.02, max_steps=30)
        expert.tilt = None
    return expert.scene.joints[name].qpos >= goal


def _slide_contact(joint) -> tuple[np.ndarray, float]:
    """The middle of the face of a slide's body that leads against its axis, 1.5 cm off it."""
    centre = (joint.lo + joint.hi) / 2
    half = np.abs(joint.axis) @ ((joint.hi - joint.lo) / 2)
    return centre - joint.axis * (half + 0.015), half


def _hinge_grip(joint, knob: bool) -> tuple[float, float]:
    """The radius (from the hinge axis) and height to push a hinged body at: a door two thirds of
    the way out, a knob at its rim."""
    centre = (joint.lo + joint.hi) / 2
    if knob:
        return 0.8 * float(np.min(joint.hi[:2] - joint.lo[:2]) / 2), float(joint.hi[2] - 0.012)
    return 1.3 * float(np.linalg.norm((centre - joint.anchor)[:2])), float(centre[2])


def _spin(joint) -> float:
    """+1 when the joint's position grows counter-clockwise seen from above, else -1."""
    return 1.0 if joint.axis[2] > 0 else -1.0


def _hinge_angle(joint) -> float:
    """The heading (from a vertical hinge) of the body it turns; a knob centred on its axis: the
    side the robot comes from (-x)."""
    arm = (((joint.lo + joint.hi) / 2) - joint.anchor)[:2]
    if np.linalg.norm(arm) < 0.01:
        arm = np.array([-1.0, 0.0])
    return math.atan2(arm[1], arm[0])


def _hinge_contact(joint, angle: float, radius: float, height: float, lead: float) -> np.ndarray:
    """A point ``radius`` from a vertical hinge at heading ``angle`` (+ ``lead`` rad the way the
    position grows), on the side of the body that trails as it turns."""
    spin = _spin(joint)
    heading = angle + spin * lead
    radial = np.array([math.cos(heading), math.sin(heading)])
    tangent = spin * np.array([-radial[1], radial[0]])  # where the body goes as the position grows
    thickness = float(np.abs(tangent) @ ((joint.hi - joint.lo)[:2] / 2)) if lead == 0.0 else 0.0
    point = joint.anchor[:2] + radius * radial - tangent * (min(thickness, 0.04) + 0.02)
    return np.array([*point, height])


# -- measurement --------------------------------------------------------------------------------
def run_episode(sim, expert: Expert, init_state: int, max_steps: int = MAX_STEPS) -> dict:
    """One episode of ``expert`` on ``sim`` (a ``LiberoSim`` with ``privileged_state=True``) from
    init state ``init_state``: success (the suite's check), steps, and the phase it ended in."""
    obs = sim.reset(init_state)
    steps = 0
    success = False
    while steps < max_steps:
        obs = sim.step(expert.act(obs.state))
        steps += 1
        if obs.success:
            success = True
            break
    return {"init_state": init_state, "success": success, "steps": steps, "phase": expert.phase}


def parse_range(text: str) -> list[int]:
    values: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        values += list(range(int(first), int(last or first) + 1))
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m crt_bridge.sim.libero_expert",
                                     description="LIBERO-10 scripted experts' success over init states")  # fmt: skip
    parser.add_argument("--tasks", default="0", help="task indices, e.g. 0,1,5 or 0-9")
    parser.add_argument("--init-states", default="0-49", help="init state indices, e.g. 0-49")
    parser.add_argument("--max-steps", type=int, default=MAX_STEPS)
    parser.add_argument("--seed", type=int, default=0, help="the run seed (fixture placement per episode)")
    parser.add_argument("--out", help="write the results JSON here")
    parser.add_argument("--episodes-out", help="append one JSON line per episode here")
    parser.add_argument("--markdown", help="write the per-task table (Markdown) here")
    args = parser.parse_args(argv)

    from crt_bridge.sim.libero import LiberoSim

    results = {"suite": "libero_10", "max_steps": args.max_steps, "seed": args.seed,
               "init_states": args.init_states, "code_sha256": code_sha256(), "tasks": {}}  # fmt: skip
    episodes_out = open(args.episodes_out, "a") if args.episodes_out else None  # noqa: SIM115
    try:
        for index in parse_range(args.tasks):
            task = f"libero_10/{index}"
            sim = LiberoSim(str(index), seed=args.seed, cameras=[], privileged_state=True)
            layout = layout_for(task)
            records = []
            started = time.monotonic()
            try:
                for init_state in parse_range(args.init_states):
                    record = run_episode(sim, Expert(layout), init_state, args.max_steps)
                    records.append(record)
                    line = {"task": task} | record
                    print(json.dumps(line), file=sys.stderr, flush=True)
                    if episodes_out:
                        print(json.dumps(line), file=episodes_out, flush=True)
            finally:
                sim.close()
            k, n = sum(r["success"] for r in records), len(records)
            lo, hi = wilson(k, n)
            results["tasks"][task] = {
                "instruction": sim.instruction,
                "goal": [list(p) for p in layout.goal],
                "successes": k,
                "episodes": n,
                "success_rate": round(k / n, 4) if n else None,
                "wilson95": [round(lo, 4), round(hi, 4)],
                "median_steps_success": float(np.median([r["steps"] for r in records if r["success"]]))
                if k else None,
                "failed_init_states": [r["init_state"] for r in records if not r["success"]],
                "failed_phases": sorted({r["phase"] for r in records if not r["success"]}),
                "wall_s": round(time.monotonic() - started, 1),
            }
            print(f"{task}: {k}/{n} [{lo:.2f}, {hi:.2f}]", file=sys.stderr, flush=True)
    finally:
        if episodes_out:
            episodes_out.close()
    text = json.dumps(results, indent=2) + "\n"
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(markdown_table(results))
    return 0


def code_sha256() -> dict[str, str]:
    """The SHA-256 of the files that decide the experts' actions, to tie results to the code."""
    import hashlib
    from pathlib import Path

    here = Path(__file__).parent
    names = ("libero_expert.py", "libero_scene.py")
    return {name: hashlib.sha256((here / name).read_bytes()).hexdigest() for name in names}


def markdown_table(results: dict) -> str:
    """One row per task: successes k/n, the Wilson 95 % interval, median steps of the successes."""
    lines = [
        "| task | instruction | success | Wilson 95 % | median steps (successes) | failed init states |",
        "|---|---|---|---|---|---|",
    ]
    for task, row in results["tasks"].items():
        lo, hi = row["wilson95"]
        steps = row["median_steps_success"]
        failed = ", ".join(str(i) for i in row["failed_init_states"]) or "-"
        lines.append(f"| `{task}` | {row['instruction']} | {row['successes']}/{row['episodes']} | "
                     f"[{lo:.2f}, {hi:.2f}] | {'-' if steps is None else f'{steps:.0f}'} | {failed} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
