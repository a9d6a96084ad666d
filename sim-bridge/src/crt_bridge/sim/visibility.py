"""What a Meta-World camera can show a policy of its task, and what the centered square takes away.

Two questions the closed-loop table raises and pixels alone cannot answer:

- **Is the goal in the picture at all?** Reach and pick-place put their goal at a marker drawn
  from a box (``env.goal_space``) in all three axes. One image fixes the marker's direction from
  the camera, not its depth: every point of the box on that ray projects to the same pixel. ``depth_span`` is
  the length of that stretch of ray. Where it is longer than the task's success radius (reach
  5 cm, pick-place 7 cm), no single-camera policy, however large, can know where to go.
- **What does the centered square cover?** The paper's centered square blacks out the middle
  ``side`` of the frame. Whether the object, the goal and the gripper project inside it, at the
  start and along the scripted expert's trajectory, says whether a restorer has anything left
  to restore there (the pixels under the square are gone; only context can be inpainted).

The projection is MuJoCo's pinhole camera (``fovy``, square pixels) into the frame as
:class:`~crt_bridge.sim.metaworld.MetaWorldSim` publishes it (``corner*`` turned upright).
``crt-visibility`` writes the per-task table; its test checks the projection against the pixel
where the rendered goal marker really is.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT

# The paper's centered square at our default (``services/corruption``: side 0.3 of min(H, W)).
SQUARE_SIDE = 0.3
# Tasks whose goal is only a marker at a point drawn from ``env.goal_space`` in all three axes
# (Meta-World's reset_model: ``_target_pos = goal_pos[-3:]``). Push's goal is drawn the same way
# but then put on the table at the puck's height, so its depth is known; the fixture tasks' goals
# move with a fixture the camera sees.
FREE_MARKER_TASKS = ("reach-v3", "pick-place-v3", "reach-wall-v3", "pick-place-wall-v3")


def _focal_px(model, camera: str, size: int) -> float:
    """The pinhole focal length in pixels of a ``size``² frame (MuJoCo's ``fovy`` is vertical)."""
    return (size / 2) / np.tan(np.deg2rad(model.cam_fovy[model.camera(camera).id]) / 2)


def project(model, data, camera: str, point, size: int, flipped: bool) -> tuple[float, float]:
    """Pixel ``(u, v)`` (column, row; origin top-left) of a world point in a ``size``² frame of
    ``camera``; ``flipped`` turns it 180° as the published ``corner*`` frames are."""
    cam = data.cam(camera)
    rotation = cam.xmat.reshape(3, 3)
    x, y, z = rotation.T @ (np.asarray(point, dtype=np.float64) - cam.xpos)
    if z >= 0:
        raise ValueError(f"point {list(point)} is behind camera {camera!r}")
    focal = _focal_px(model, camera, size)
    u, v = size / 2 + focal * x / -z, size / 2 - focal * y / -z  # MuJoCo cameras look down -z, y up
    if flipped:
        u, v = size - u, size - v
    return float(u), float(v)


def pixels_per_cm(model, data, camera: str, point, size: int) -> float:
    """How many pixels 1 cm spans, facing the camera, at a world point's depth in a ``size``² frame."""
    cam = data.cam(camera)
    depth = -(cam.xmat.reshape(3, 3).T @ (np.asarray(point, dtype=np.float64) - cam.xpos))[2]
    return float(_focal_px(model, camera, size) * 0.01 / depth)


def in_frame(u: float, v: float, size: int) -> bool:
    return 0 <= u < size and 0 <= v < size


def under_centered_square(u: float, v: float, size: int, side: float = SQUARE_SIDE) -> bool:
    """Whether pixel ``(u, v)`` lies in the centered square of ``side`` × ``size`` pixels."""
    half = side * size / 2
    return abs(u - size / 2) <= half and abs(v - size / 2) <= half


def depth_span(camera_pos, point, low, high) -> float:
    """Length (m) of the ray from ``camera_pos`` through ``point`` inside the box [low, high]:
    how far along the line of sight a point drawn from that box may lie and look the same."""
    origin = np.asarray(camera_pos, dtype=np.float64)
    direction = np.asarray(point, dtype=np.float64) - origin
    direction /= np.linalg.norm(direction)
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    near, far = 0.0, np.inf  # a ray: only what lies in front of the camera
    for axis in range(3):
        if direction[axis] == 0:  # parallel to this slab: inside it everywhere or nowhere
            if not low[axis] <= origin[axis] <= high[axis]:
                return 0.0
            continue
        t0, t1 = sorted(((low[axis] - origin[axis]) / direction[axis], (high[axis] - origin[axis]) / direction[axis]))
        near, far = max(near, t0), min(far, t1)
    return float(max(0.0, far - near))


@dataclass
class TaskSight:
    task: str
    scenes: int
    # Share of scenes whose object / goal project inside the frame at the start, and the object's
    # scale there (pixels per cm, median).
    object_in_frame_at_start: float
    goal_in_frame_at_start: float
    object_pixels_per_cm: float
    # Share of scenes whose object / goal / gripper project under the square at the start.
    object_hidden_at_start: float
    goal_hidden_at_start: float
    gripper_hidden_at_start: float
    # Share of the scripted expert's steps (all scenes) with the gripper / object under the square.
    gripper_hidden_along_expert: float
    object_hidden_along_expert: float
    # Whether the goal is a free marker (FREE_MARKER_TASKS), and then
    # the median and max depth span of that box along the line of sight to it (m); None otherwise.
    goal_is_free_marker: bool
    goal_depth_span_median: float | None
    goal_depth_span_max: float | None


def task_sight(task: str, *, seed: int, scenes: int, size: int = 120, camera: str = "corner2",
               side: float = SQUARE_SIDE, max_steps: int = 200, camera_placement: str = DEFAULT_PLACEMENT) -> TaskSight:
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim, needs_flip

    sim = MetaWorldSim(task, seed=seed, width=size, height=size, cameras=[camera], max_steps=max_steps,
                       camera_placement=camera_placement)
    env, expert = sim._env, MetaWorldExpert()
    flipped = needs_flip(camera)

    def pixel(point) -> tuple[float, float]:
        return project(env.model, env.data, camera, point, size, flipped)

    def hidden(point) -> bool:
        return under_centered_square(*pixel(point), size, side)

    start = {"object": [], "goal": [], "gripper": []}
    framed = {"object": [], "goal": []}
    scale = []
    along = {"object": [], "gripper": []}
    spans, marker = [], task in FREE_MARKER_TASKS
    try:
        for episode in range(scenes):
            obs = sim.reset(episode)  # a variation drawn from (seed, episode): two episodes may share one
            obj = env._get_pos_objects()[:3]  # the task's object of interest (a puck, a handle, a button)
            framed["object"].append(in_frame(*pixel(obj), size))
            framed["goal"].append(in_frame(*pixel(env._target_pos), size))
            scale.append(pixels_per_cm(env.model, env.data, camera, obj, size))
            start["object"].append(hidden(obj))
            start["goal"].append(hidden(env._target_pos))
            start["gripper"].append(hidden(env.tcp_center))
            if marker:
                if not np.allclose(env._target_pos, env._last_rand_vec[-3:]):
                    raise RuntimeError(f"{task}: the goal is not the drawn point; FREE_MARKER_TASKS is out of date")
                spans.append(depth_span(env.data.cam(camera).xpos, env._target_pos,
                                        env.goal_space.low, env.goal_space.high))
            state = obs.state
            for _ in range(max_steps):
                along["gripper"].append(hidden(env.tcp_center))
                along["object"].append(hidden(env._get_pos_objects()[:3]))
                step = sim.step(expert.action(sim.task, state), render=False)
                state = step.state
                if step.success or step.truncated:
                    break
    finally:
        sim.close()
    return TaskSight(
        task=task, scenes=scenes,
        object_in_frame_at_start=float(np.mean(framed["object"])),
        goal_in_frame_at_start=float(np.mean(framed["goal"])),
        object_pixels_per_cm=float(np.median(scale)),
        object_hidden_at_start=float(np.mean(start["object"])),
        goal_hidden_at_start=float(np.mean(start["goal"])),
        gripper_hidden_at_start=float(np.mean(start["gripper"])),
        gripper_hidden_along_expert=float(np.mean(along["gripper"])),
        object_hidden_along_expert=float(np.mean(along["object"])),
        goal_is_free_marker=marker,
        goal_depth_span_median=float(np.median(spans)) if marker else None,
        goal_depth_span_max=float(np.max(spans)) if marker else None,
    )


def markdown(rows: list[TaskSight], settings: dict) -> str:
    def pct(x: float) -> str:
        return f"{100 * x:.0f} %"

    def cm(x: float | None) -> str:
        return "" if x is None else f"{100 * x:.1f}"

    lines = [
        f"# What `{settings['camera']}` ({settings['camera_placement']} placement) shows of each task, and what the "
        "centered square covers",
        "",
        f"`crt-visibility {' '.join(settings['argv'])}`: {settings['scenes']} scenes per task (MT1 seed "
        f"{settings['seed']}), {settings['size']}² frames, square side {settings['side']} (the corruption engine's "
        "default), the scripted expert's trajectory up to its success or "
        f"{settings['max_steps']} steps. A point is under the square when its projection is.",
        "",
        "| task | object, goal in the frame at start | pixels per cm at the object | under the square at start: "
        "object, goal, gripper | under the square along the expert: gripper, object | goal depth span along the "
        "line of sight, median / max (cm) |",
        "|---|---|---:|---|---|---:|",
    ]
    for r in rows:
        span = (f"{cm(r.goal_depth_span_median)} / {cm(r.goal_depth_span_max)}" if r.goal_is_free_marker
                else "(depth known)")
        lines.append(f"| {r.task} | {pct(r.object_in_frame_at_start)}, {pct(r.goal_in_frame_at_start)} | "
                     f"{r.object_pixels_per_cm:.1f} | {pct(r.object_hidden_at_start)}, {pct(r.goal_hidden_at_start)}, "
                     f"{pct(r.gripper_hidden_at_start)} | {pct(r.gripper_hidden_along_expert)}, "
                     f"{pct(r.object_hidden_along_expert)} | {span} |")
    lines += [
        "",
        "Depth span (reach and pick-place, whose goal is a free marker drawn in three axes): the stretch of the",
        "line of sight through the marker that lies in the box it is drawn from (`env.goal_space`); every point",
        "of it renders at the same pixel. Reach succeeds within 5 cm of the goal, pick-place within 7 cm",
        "(Meta-World's `evaluate_state`). \"Depth known\": the goal sits on the table (push) or moves with a",
        "fixture in view.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="crt-visibility", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", required=True, help="Meta-World task names (reach-v3 ...)")
    parser.add_argument("--seed", type=int, default=500, help="MT1 seed of the scenes (default: 500, dev)")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--size", type=int, default=120)
    parser.add_argument("--camera", default="corner2")
    parser.add_argument("--camera-placement", default=DEFAULT_PLACEMENT, choices=sorted(CAMERA_PLACEMENTS),
                        help="the XML's camera poses, or LeRobot's Meta-World env's corner2 (nearer the table)")
    parser.add_argument("--side", type=float, default=SQUARE_SIDE)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--out", type=Path, required=True, help="folder for visibility.json and README.md")
    args = parser.parse_args(argv)
    rows = []
    for task in args.tasks:
        row = task_sight(task, seed=args.seed, scenes=args.scenes, size=args.size, camera=args.camera,
                         side=args.side, max_steps=args.max_steps, camera_placement=args.camera_placement)
        print(json.dumps(asdict(row)), flush=True)
        rows.append(row)
    settings = {"argv": argv, "seed": args.seed, "scenes": args.scenes, "size": args.size, "camera": args.camera,
                "camera_placement": args.camera_placement, "side": args.side, "max_steps": args.max_steps}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "visibility.json").write_text(json.dumps({"settings": settings, "tasks": [asdict(r) for r in rows]},
                                                         indent=2) + "\n")
    (args.out / "README.md").write_text(markdown(rows, settings))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
