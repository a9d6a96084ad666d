"""``crt-sim``: runs benchmark episodes and bridges them to the bus.

    crt-sim --task reach-v3 --episodes 5 --width 224 --height 224          # Meta-World MT1
    crt-sim --benchmark mt50 --episodes 1 --results mt50.jsonl              # all 50 tasks
    crt-sim --task libero_10/3 --episodes 2                                 # LIBERO-10, 360²
    crt-sim --task libero_10/5 --privileged-state      # + the scene, for crt-expert (no policy)

One Frame per control step on ``robot/cam/raw`` (every camera, the state, the instruction, task,
episode and step ids, the seed, this node's hop); the Action for that step from ``robot/action``.
One JSON line per episode (task, episode, seed, success, steps, timeouts, ...) on stdout or
``--results``. Episode ids run on across tasks, so every frame of a run has its own (episode, step).
"""

from __future__ import annotations

import argparse
import logging
import sys

from crt_bridge.bus import HopPublisher, LatestSubscriber, add_bus_arguments, keys, open_session_from_args
from crt_bridge.bus.session import frame_pool_from_args
from crt_bridge.logs import setup_logging
from crt_bridge.sim import BENCHMARKS, RENDER_QUALITIES, default_size, make_simulator, resolve_tasks
from crt_bridge.sim.bridge import NODE, Bridge, BridgeConfig
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS

log = logging.getLogger("crt-sim")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="crt-sim", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", action="append", default=[], help="metaworld/<name>-v3 (or bare name), libero_10/<0-9>")
    p.add_argument("--benchmark", choices=BENCHMARKS, help="every task of a benchmark")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--camera", action="append", help="camera to publish (repeatable; default corner2 / both LIBERO)")
    p.add_argument("--width", type=int, help="image width (default: the paper's, 480 Meta-World, 360 LIBERO)")
    p.add_argument("--height", type=int, help="image height (default as --width)")
    p.add_argument("--render-quality", choices=RENDER_QUALITIES,
                   help="LIBERO: default (robosuite's settings, what the shipped LIBERO models saw) or fast "
                        "(no multisampling, shadows, reflections); Meta-World is always fast")  # fmt: skip
    p.add_argument("--camera-placement", choices=sorted(CAMERA_PLACEMENTS),
                   help="Meta-World: the XML's camera poses (default) or LeRobot's Meta-World env's corner2, nearer "
                        "the table (what SmolVLA's MT50 numbers saw)")  # fmt: skip
    p.add_argument("--privileged-state", action="store_true",
                   help="LIBERO: the frame's state goes on, after its 9 proprio floats, with the task's privileged "
                        "scene (object, fixture and region poses, fixture joints) that crt-expert reads; policies "
                        "must not see it")  # fmt: skip
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--action-timeout-s", type=float, default=5.0, help="lockstep: wait this long for each action")
    p.add_argument("--on-timeout", choices=("continue", "end"), default="continue", help="lockstep: after a timeout")
    p.add_argument("--rate-hz", type=float, default=20.0, help="realtime: camera rate")
    p.add_argument("--max-steps", type=int, help="cap on steps per episode (default: the task's horizon)")
    p.add_argument("--keep-going-after-success", action="store_true", help="do not end an episode on success")
    p.add_argument("--wait-subscriber-s", type=float, default=30.0, help="wait this long for a frame subscriber")
    p.add_argument("--frames-key", default=keys.CAM_RAW)
    p.add_argument("--action-key", default=keys.ACTION)
    p.add_argument("--results", help="append episode results (JSON lines) here instead of stdout")
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(log.name)
    try:
        tasks = resolve_tasks(args.task, args.benchmark)
        config = BridgeConfig(
            mode=args.mode,
            action_timeout_s=args.action_timeout_s,
            on_timeout=args.on_timeout,
            rate_hz=args.rate_hz,
            max_steps=args.max_steps,
            end_on_success=not args.keep_going_after_success,
        )
        if args.episodes < 1:
            raise ValueError("--episodes must be at least 1")
        for size in (args.width, args.height):
            if size is not None and not 16 <= size <= 4096:
                raise ValueError(f"image sides must be in 16..4096, got {size}")
    except ValueError as err:
        print(f"crt-sim: {err}", file=sys.stderr)
        return 2

    out = open(args.results, "a") if args.results else sys.stdout  # noqa: SIM115
    session = open_session_from_args(args)
    episode = 0
    successes = 0
    try:
        frames = HopPublisher(session, args.frames_key, NODE, shm=frame_pool_from_args(args))
        actions = LatestSubscriber.actions(session, args.action_key)
        if not frames.wait_for_subscriber(args.wait_subscriber_s):
            print(f"crt-sim: no subscriber on {args.frames_key} within {args.wait_subscriber_s} s", file=sys.stderr)
            return 1
        for task in tasks:
            width = args.width or args.height or default_size(task)
            height = args.height or width
            try:
                sim = make_simulator(task, seed=args.seed, width=width, height=height, cameras=args.camera,
                                     render_quality=args.render_quality,
                                     privileged_state=args.privileged_state,
                                     camera_placement=args.camera_placement)  # fmt: skip
            except ValueError as err:
                print(f"crt-sim: {err}", file=sys.stderr)
                return 2
            try:
                bridge = Bridge(sim, frames, actions, args.seed, config)
                for _ in range(args.episodes):
                    result = bridge.run_episode(episode)
                    successes += result.success
                    print(result.to_json(), file=out, flush=True)
                    episode += 1
            finally:
                sim.close()
    finally:
        session.close()
        if out is not sys.stdout:
            out.close()
    log.info("%d/%d episodes succeeded", successes, episode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
