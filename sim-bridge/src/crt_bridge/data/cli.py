"""``crt-dataset``: clean frame sets from expert trajectories, and paired (corrupted, clean) sets.

    crt-dataset metaworld OUT --task reach-v3 --task drawer-close-v3 --episodes 2 --width 128
    crt-dataset metaworld OUT --benchmark mt50 --episodes 1            # every MT50 task, paper's 480²
    crt-dataset metaworld OUT --task reach-v3 --seed 500 --purpose dev    # held out, for choosing models
    crt-dataset metaworld OUT --task reach-v3 --seed 1000 --purpose test  # held out, the final score
    crt-dataset libero OUT --task 0 --episodes 2 --steps 120            # LIBERO-10, 360², both cameras
    crt-dataset libero OUT --expert --task 0 --episodes 3 --width 128 --every 4   # task demonstrations
    crt-dataset libero OUT --expert --task 0 --seed 1000 --purpose test          # test init states 35-49
    crt-dataset pair OUT OUT-lines50 --corruption horizontal-lines:0.5 --seed 7
    crt-dataset gate-sets models/gate/metaworld.toml OUT                 # the detector's data (split file)
    crt-dataset synthetic OUT --episodes 5 --steps 8 --size 32          # procedural frames, no simulator

The clean set's layout is in :mod:`crt_bridge.data.clean_set`, the recorders in
:mod:`crt_bridge.data.recorders`, the pairing in :mod:`crt_bridge.data.pairs`.

Meta-World: the scripted expert of ``metaworld.policies`` drives each episode; only successful
episodes are kept (failed ones are tried again with the next episode id, up to ``--max-attempts``).
LIBERO-10: with ``--expert``, the scripted expert does the task from the init states of the set's
``--purpose`` (training 0-29, dev 30-34, test 35-49), successful episodes only; without it (the first
sets), a seeded scripted motion moves the arm through the workspace from the init states: clean
views of the real scenes, not task demonstrations.

A paired set is the clean set through ``crt-corrupt --pairs`` (the engine corrupt-node runs, one
process, each frame with its own episode, step and camera): ``OUT/pairs.jsonl``, one line per pair
(task, episode, step, camera, spec, seed, and the paths ``clean/<path>`` and ``corrupted/<path>``
relative to OUT; the clean image is hard-linked or copied in, so a paired set stands alone).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from crt_bridge.data.pairs import build_pairs
from crt_bridge.data.recorders import PURPOSES, record_libero, record_libero_expert, record_metaworld
from crt_bridge.data.synthetic import record_synthetic
from crt_bridge.logs import setup_logging
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT
from crt_bridge.sim.render_styles import STYLES

log = logging.getLogger("crt-dataset")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crt-dataset", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    mw = sub.add_parser("metaworld", help="clean frames of successful scripted-expert episodes")
    mw.add_argument("out", type=Path)
    mw.add_argument("--task", action="append", default=[], help="MT50 task name (repeatable)")
    mw.add_argument("--benchmark", choices=("mt50",), help="every MT50 task")
    mw.add_argument("--max-attempts", type=int, default=5, help="give up after episodes x this many tries per task")
    mw.add_argument("--render-style", default="fast", choices=sorted(STYLES),
                    help="render quality and light/camera jitter (crt_bridge.sim.render_styles)")
    mw.add_argument("--keep-failed", action="store_true", help="keep episodes the expert failed too")
    mw.add_argument("--camera-placement", default=DEFAULT_PLACEMENT, choices=sorted(CAMERA_PLACEMENTS),
                    help="the XML's camera poses, or LeRobot's Meta-World corner2 (nearer the table)")
    mw.add_argument("--purpose", choices=PURPOSES, default="train",
                    help="dev / test: a held-out set from the dev seeds (500-999: choosing between trained models) "
                         "or the test seeds (1000-1999: the final score), for crt-eval-restore; crt-train refuses both")
    lib = sub.add_parser("libero", help="clean frames of LIBERO-10 scenes under a scripted workspace sweep")
    lib.add_argument("out", type=Path)
    lib.add_argument("--task", action="append", type=int, default=[], help="LIBERO-10 task index (default: all 10)")
    lib.add_argument("--steps", type=int, default=100, help="control steps per episode (the sweep's)")
    lib.add_argument("--expert", action="store_true",
                     help="task demonstrations by the scripted expert (in the closed loop's fast render), not sweeps")
    lib.add_argument("--purpose", choices=PURPOSES, default="train",
                     help="with --expert: the init states (train 0-29, dev 30-34 with a dev seed, test 35-49 with a "
                          "test seed)")
    for command, size in ((mw, 480), (lib, 360)):
        command.add_argument("--episodes", type=int, default=1, help="episodes (kept) per task")
        command.add_argument("--seed", type=int, default=0)
        command.add_argument("--width", type=int, default=size)
        command.add_argument("--height", type=int, help="default: as --width")
        command.add_argument("--camera", action="append", help="camera (repeatable)")
        command.add_argument("--every", type=int, default=1, help="keep every k-th step")
        command.add_argument("--max-steps", type=int, help="episode step cap (Meta-World; LIBERO's expert)")
    synth = sub.add_parser("synthetic", help="procedural clean frames (no simulator): for tests and smoke runs")
    synth.add_argument("out", type=Path)
    synth.add_argument("--episodes", type=int, default=4)
    synth.add_argument("--steps", type=int, default=8, help="frames per episode")
    synth.add_argument("--size", type=int, default=64)
    synth.add_argument("--seed", type=int, default=0)
    gate = sub.add_parser("gate-sets", help="the corruption detector's clean and paired sets from a split file")
    gate.add_argument("split", type=Path, help="split file, e.g. models/gate/metaworld.toml")
    gate.add_argument("out", type=Path)
    gate.add_argument("--corruption-seed", type=int, default=0)
    pair = sub.add_parser("pair", help="corrupt a clean set through crt-corrupt into a paired set")
    pair.add_argument("clean", type=Path)
    pair.add_argument("out", type=Path)
    pair.add_argument("--corruption", required=True, help="corruption spec, e.g. horizontal-lines:0.5")
    pair.add_argument("--seed", type=int, default=0)
    pair.add_argument("--crt-corrupt", help="path of the crt-corrupt binary (default: as crt_bridge.binaries finds it)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    setup_logging(log.name)
    try:
        if args.command == "pair":
            count = build_pairs(args.clean, args.out, spec=args.corruption, seed=args.seed, binary=args.crt_corrupt)
            print(json.dumps({"pairs": count, "out": str(args.out)}))
            return 0
        if args.command == "gate-sets":
            from crt_bridge.data.gate_sets import build_gate_sets

            plans = build_gate_sets(args.split, args.out, corruption_seed=args.corruption_seed)
            print(json.dumps({"paired_sets": len(plans), "out": str(args.out)}))
            return 0
        if args.command == "synthetic":
            writer = record_synthetic(args.out, episodes=args.episodes, steps=args.steps, size=args.size,
                                      seed=args.seed)
            print(json.dumps({"episodes": writer.kept, "images": writer.images, "out": str(args.out)}))
            return 0
        if args.episodes < 1 or args.every < 1:
            raise ValueError("--episodes and --every must be at least 1")
        # What both recorders take: how many episodes, the render, which steps are kept.
        common = {"episodes": args.episodes, "seed": args.seed, "width": args.width,
                  "height": args.height or args.width, "cameras": args.camera, "every": args.every}
        if args.command == "metaworld":
            from crt_bridge.sim import resolve_tasks

            writer = record_metaworld(args.out, resolve_tasks(args.task, args.benchmark), **common,
                                      max_steps=args.max_steps, max_attempts=args.max_attempts,
                                      render_style=args.render_style, keep_failed=args.keep_failed,
                                      purpose=args.purpose, camera_placement=args.camera_placement)
        elif args.expert:
            writer = record_libero_expert(args.out, args.task or list(range(10)), **common, purpose=args.purpose,
                                          max_steps=args.max_steps)
        else:
            if args.purpose != "train":
                raise ValueError("--purpose is for --expert sets (the sweeps are training views)")
            writer = record_libero(args.out, args.task or list(range(10)), **common, steps=args.steps)
        print(json.dumps({"episodes": writer.kept, "images": writer.images, "out": str(args.out)}))
        return 0
    except (ValueError, OSError, RuntimeError) as err:
        print(f"crt-dataset: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
