"""Render and lockstep timings of the simulator bridge, printed as a Markdown table.

    .venv/bin/python sim-bridge/bench/render_fps.py                      # Meta-World, 64..480 px
    .venv/bin/python sim-bridge/bench/render_fps.py --libero --sizes 128 360
    .venv/bin/python sim-bridge/bench/render_fps.py --lockstep --sizes 128 224

- render fps: camera renders per second of one Meta-World camera (corner2), fast-render settings,
  at a fixed scene (no physics), for ``--seconds`` each.
- sim steps/s: physics step + render, scripted expert actions, in-process (no bus).
- lockstep steps/s: crt-sim and crt-expert as two processes over the loopback bus.
- LIBERO: env steps/s with both cameras rendered (robosuite renders inside every step).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from crt_bridge.sim.gl import configure_gl

BIN = Path(sys.executable).parent


def render_fps(size: int, seconds: float) -> float:
    from crt_bridge.sim.metaworld import MetaWorldSim

    sim = MetaWorldSim("reach-v3", seed=0, width=size, height=size)
    try:
        sim.reset(0)
        sim.render()
        count, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            sim.render()
            count += 1
        return count / (time.perf_counter() - start)
    finally:
        sim.close()


def sim_steps_per_s(size: int, steps: int) -> float:
    from crt_bridge.sim.expert import MetaWorldExpert
    from crt_bridge.sim.metaworld import MetaWorldSim

    sim = MetaWorldSim("reach-v3", seed=0, width=size, height=size)
    expert = MetaWorldExpert()
    try:
        obs = sim.reset(0)
        start = time.perf_counter()
        for _ in range(steps):
            obs = sim.step(expert.action(sim.task, obs.state))
        return steps / (time.perf_counter() - start)
    finally:
        sim.close()


def lockstep_steps_per_s(size: int, steps: int) -> float:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = str(sock.getsockname()[1])
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results.jsonl"
        expert = subprocess.Popen(
            [str(BIN / "crt-expert"), "--zenoh-port", port, "--idle-timeout-s", "20"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            subprocess.run(
                [str(BIN / "crt-sim"), "--task", "reach-v3", "--width", str(size), "--zenoh-port", port,
                 "--max-steps", str(steps), "--keep-going-after-success", "--results", str(results)],
                check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600,
            )  # fmt: skip
        finally:
            expert.kill()
            expert.wait()
        result = json.loads(results.read_text().splitlines()[0])
        assert result["timeouts"] == 0, result
        return result["steps_per_s"]


def libero_steps_per_s(size: int, steps: int) -> float:
    from crt_bridge.sim.libero import LiberoSim

    sim = LiberoSim("0", seed=0, width=size, height=size)
    try:
        sim.reset(0)
        start = time.perf_counter()
        for _ in range(steps):
            sim.step(np.zeros(7))
        return steps / (time.perf_counter() - start)
    finally:
        sim.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 224, 360, 480])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--lockstep", action="store_true", help="also run crt-sim + crt-expert over the bus")
    parser.add_argument("--libero", action="store_true", help="LIBERO-10 task 0 instead of Meta-World")
    args = parser.parse_args()
    backend = configure_gl()
    print(f"MUJOCO_GL={backend}, {os.cpu_count()} CPUs")
    if args.libero:
        print("| size | LIBERO env steps/s (2 cameras) |\n|---|---|")
        for size in args.sizes:
            print(f"| {size}² | {libero_steps_per_s(size, args.steps):.1f} |", flush=True)
        return 0
    header = "| size | render fps | sim steps/s |" + (" lockstep steps/s |" if args.lockstep else "")
    print(header)
    print("|---" * (header.count("|") - 1) + "|")
    for size in args.sizes:
        row = f"| {size}² | {render_fps(size, args.seconds):.1f} | {sim_steps_per_s(size, args.steps):.1f} |"
        if args.lockstep:
            row += f" {lockstep_steps_per_s(size, args.steps):.1f} |"
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
