"""The closed loop in real time at 30 Hz, with and without CPU contention: missed control periods
and the age of the actions the robot gets.

    .venv/bin/python bench/realtime_load.py --episodes 6 --hogs 2 \
        --out bench/results/realtime-load-$(date +%F).md          # and .json beside it

The real graph, as crt-eval starts it (corrupt-node, crt-node with the shipped CRT, crt-vla with the
pixel policy, release nodes), the condition ``--corruption`` + CRT, and the sim bridge in real-time
mode (``crt_bridge.sim.bridge``: a frame every period whether or not an action came; each tick
applies the newest action of the episode). The same episodes (scenes) run twice: on the machine as
it is, then with ``--hogs`` busy processes competing for the cores (at the same priority as the
graph). Per run: ticks that started after their deadline (missed periods), ticks with no action to
apply, the applied actions' age in steps and in ms (frame out to action applied), success.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import tempfile
from datetime import datetime
from pathlib import Path

from crt_node import free_port  # bench/ is on sys.path when run as a script

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, open_session
from crt_bridge.eval.graph import Graph, GraphPlan
from crt_bridge.eval.table import Condition
from crt_bridge.sim.bridge import Bridge, BridgeConfig

REPO = Path(__file__).resolve().parents[1]


def hog() -> None:
    while True:
        pass


def run_episodes(bridge: Bridge, episodes: list[int]) -> list[dict]:
    return [json.loads(bridge.run_episode(episode).to_json()) for episode in episodes]


def summary(results: list[dict]) -> dict:
    steps = sum(r["steps"] for r in results)
    ages = [r["action_age_ms_p50"] for r in results if r["action_age_ms_p50"] is not None]
    return {
        "episodes": len(results),
        "success": sum(r["success"] for r in results),
        "steps": steps,
        "late_ticks": sum(r["late_ticks"] for r in results),
        "ticks_without_action": sum(r["timeouts"] for r in results),
        "action_age_steps_p50_median": statistics.median(r["action_age_steps_p50"] for r in results
                                                         if r["action_age_steps_p50"] is not None),
        "action_age_steps_max": max(r["action_age_steps_max"] or 0 for r in results),
        "action_age_ms_p50_median": round(statistics.median(ages), 1) if ages else None,
        "action_age_ms_max": max(r["action_age_ms_max"] or 0 for r in results),
        "steps_per_s_median": statistics.median(r["steps_per_s"] for r in results),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="button-press-topdown-v3")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--rate-hz", type=float, default=30.0)
    parser.add_argument("--max-steps", type=int, default=150)
    parser.add_argument("--corruption", default="gaussian-noise:0.2")
    parser.add_argument("--no-crt", action="store_true", help="the corrupted frames straight to the policy")
    parser.add_argument("--hogs", type=int, default=2, help="busy processes in the loaded run")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    from crt_bridge.sim.metaworld import MetaWorldSim

    port = free_port()
    logs = Path(tempfile.mkdtemp(prefix="realtime-load-"))
    plan = GraphPlan(zenoh_port=port, corruption_seed=0, needs_crt=not args.no_crt,
                     model=REPO / "models/metaworld.onnx", gate="always", detector=None, threshold=0.5, crt_threads=1,
                     policy_path=REPO / "sim-bridge/checkpoints/metaworld-pixel", bin_dir=None, logs=logs)
    session = open_session(port=port)
    graph = Graph(session, plan)
    sim = MetaWorldSim(args.task, seed=500, width=120, height=120)
    runs = {}
    try:
        graph.ensure()
        graph.configure(Condition(args.corruption, not args.no_crt))
        frames = HopPublisher(session, keys.CAM_RAW, "sim-bridge")
        actions = LatestSubscriber.actions(session, keys.ACTION)
        config = BridgeConfig(mode="realtime", rate_hz=args.rate_hz, max_steps=args.max_steps)
        bridge = Bridge(sim, frames, actions, seed=500, config=config)
        bridge.warm_up(patience=120)
        episodes = list(range(args.episodes))
        for name, hogs in (("as is", 0), (f"{args.hogs} busy processes", args.hogs)):
            spawn = multiprocessing.get_context("spawn")
            workers = [spawn.Process(target=hog, daemon=True) for _ in range(hogs)]
            for worker in workers:
                worker.start()
            try:
                load_before = os.getloadavg()
                results = run_episodes(bridge, episodes)
                runs[name] = {"hogs": hogs, "load_before": load_before, "load_after": os.getloadavg(),
                              "summary": summary(results), "episodes": results}
            finally:
                for worker in workers:
                    worker.terminate()
    finally:
        sim.close()
        graph.stop()
        session.close()
    write(args, runs)
    return 0


def write(args, runs: dict) -> None:
    args.out.with_suffix(".json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                         "runs": runs}, indent=1) + "\n")
    period_ms = 1000.0 / args.rate_hz
    lines = [
        f"# The closed loop in real time at {args.rate_hz:g} Hz, with and without contention "
        f"({datetime.now():%Y-%m-%d})",
        "",
        f"Command: `.venv/bin/python bench/realtime_load.py --episodes {args.episodes} --hogs {args.hogs} "
        f"--corruption {args.corruption}{' --no-crt' if args.no_crt else ''} --out {args.out}`. Task "
        f"`{args.task}` (dev scenes, seed 500), 120² `corner2`, condition `{args.corruption}`"
        + (" straight to crt-vla" if args.no_crt else " + CRT (corrupt-node -> crt-node `models/metaworld.onnx` -> "
           "crt-vla)") + f", the pixel policy, release nodes; period {period_ms:.1f} ms, step cap {args.max_steps}.",
        "",
        "| run | load before / after | success | steps | missed periods (late ticks) | ticks without an action "
        "| action age, steps: median p50 / max | action age, ms: median p50 / max | steps/s |",
        "|---|---|---:|---:|---:|---:|---|---|---:|",
    ]
    for name, run in runs.items():
        s = run["summary"]
        lines.append(
            f"| {name} | {run['load_before'][0]:.1f} / {run['load_after'][0]:.1f} | {s['success']}/{s['episodes']} "
            f"| {s['steps']} | {s['late_ticks']} ({100 * s['late_ticks'] / s['steps']:.1f} %) "
            f"| {s['ticks_without_action']} ({100 * s['ticks_without_action'] / s['steps']:.1f} %) "
            f"| {s['action_age_steps_p50_median']:g} / {s['action_age_steps_max']} "
            f"| {s['action_age_ms_p50_median']} / {s['action_age_ms_max']:.0f} | {s['steps_per_s_median']:.1f} |")
    lines += ["", "A missed period: the tick's frame went out after its deadline (the simulator step, the "
              "render or the machine took longer than the period). A tick without an action applies the zero "
              "action. Action age in steps: the step applied minus the step whose frame the action answers; "
              "in ms: that frame's publication to the action's application."]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main())
