"""LIBERO-10 env steps/s, before and after the lean env, A/B in one process; PSNR of fast frames.

    nice -n 19 .venv/bin/python bench/libero_speed.py --sizes 128 360 --rounds 5 --steps 20 \\
        --out bench/results/libero-speed-2026-12-16.md

Four simulators of task 0 live side by side, both cameras (agentview + wrist) at each size:

- ``before``: ``LiberoSim(stock_env=True)``, the env as it was built until now (robosuite's hard
  reset on every episode, every observable, robosuite's render settings and 640x480 buffer);
- ``after``: the lean env, ``render_quality="default"`` (the same frames as ``before``);
- ``fast-full-meshes``: the lean env, ``render_quality="fast"`` with the original visual meshes
  (no multisampling, shadows, reflections);
- ``after-fast``: the lean env, ``render_quality="fast"``: that, and visual meshes simplified to about 4 000
  triangles (``crt_bridge.sim.lean_meshes``).

Each round resets all three to the same init state and steps them through the same seeded random
actions, in an order that rotates from round to round, so a change of the machine's load touches
every variant alike; steps/s and reset seconds are the medians over the rounds. Each round also
checks that the three state vectors and success flags are equal step by step (the physics is the
same) and measures the PSNR of each camera's frames: ``after`` against ``before`` (identical frames
give inf), ``fast-full-meshes`` and ``after-fast`` against ``after``, and ``after-fast`` against
``fast-full-meshes`` (what the simplified meshes alone change).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

VARIANTS = {
    "before": {"stock_env": True, "render_quality": "default"},
    "after": {"render_quality": "default"},
    "fast-full-meshes": {"render_quality": "fast", "lean_meshes": False},
    "after-fast": {"render_quality": "fast"},
}
CAMERAS = ("agentview", "wrist")


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two uint8 images (inf when they are equal)."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def run_variant(sim, episode: int, actions: np.ndarray, reset_seed: int) -> dict:
    """One round of one variant: its reset and its steps, timed; the states, flags and frames."""
    # robosuite's reset draws the fixtures' placement from NumPy's global generator (LiberoSim seeds
    # it once, at construction): three simulators in one process would each draw other numbers.
    np.random.seed(reset_seed)
    start = time.perf_counter()
    obs = sim.reset(episode)
    reset_s = time.perf_counter() - start
    states, flags, frames = [obs.state], [obs.success], [obs.images]
    start = time.perf_counter()
    for action in actions:
        obs = sim.step(action)
        states.append(obs.state)
        flags.append(obs.success)
        frames.append(obs.images)
    steps_per_s = len(actions) / (time.perf_counter() - start)
    return {"reset_s": reset_s, "steps_per_s": steps_per_s, "states": states, "flags": flags, "frames": frames}


def frame_psnr(a: dict, b: dict) -> dict[str, float]:
    """Mean PSNR per camera over the frames of two runs (inf if every frame is equal)."""
    return {camera: statistics.fmean(psnr(x[camera], y[camera]) for x, y in zip(a["frames"], b["frames"], strict=True))
            for camera in CAMERAS}  # fmt: skip


def measure_size(size: int, rounds: int, steps: int, seed: int) -> dict:
    from crt_bridge.sim.libero import LiberoSim

    sims = {name: LiberoSim("0", seed=seed, width=size, height=size, **kw) for name, kw in VARIANTS.items()}
    names = list(sims)
    timings = {name: {"reset_s": [], "steps_per_s": []} for name in names}
    compared = (("after", "before"), ("fast-full-meshes", "after"), ("after-fast", "after"),
                ("after-fast", "fast-full-meshes"))
    psnrs: dict[str, list[dict]] = {f"{a} vs {b}": [] for a, b in compared}
    load = [os.getloadavg()[0]]
    try:
        for round_ in range(rounds):
            actions = np.random.default_rng([seed, round_]).uniform(-1.0, 1.0, size=(steps, 7))
            order = names[round_ % len(names):] + names[:round_ % len(names)]
            runs = {name: run_variant(sims[name], round_, actions, seed * 1000 + round_) for name in order}
            for name in names[1:]:
                pairs = zip(runs[name]["states"], runs["before"]["states"], strict=True)
                if not all(np.array_equal(a, b) for a, b in pairs):
                    raise AssertionError(f"{size}², round {round_}: {name}'s states differ from before's")
                if runs[name]["flags"] != runs["before"]["flags"]:
                    raise AssertionError(f"{size}², round {round_}: {name}'s success flags differ from before's")
            for name in names:
                for key in ("reset_s", "steps_per_s"):
                    timings[name][key].append(runs[name][key])
            for a, b in compared:
                psnrs[f"{a} vs {b}"].append(frame_psnr(runs[a], runs[b]))
            load.append(os.getloadavg()[0])
    finally:
        for sim in sims.values():
            sim.close()
    return {"size": size, "timings": timings, "psnr": psnrs, "load": load}


def markdown(results: list[dict], args: argparse.Namespace, command: str) -> str:
    import mujoco

    from crt_bridge.sim.gl import configure_gl

    lines = [
        f"# LIBERO-10 env steps/s, before / after ({time.strftime('%Y-%m-%d')})",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {os.cpu_count()} CPUs, {platform.platform()}, MUJOCO_GL={configure_gl()}, "
        f"mujoco {mujoco.__version__}; task libero_10/0, both cameras, {args.steps} seeded random "
        f"actions per round, {args.rounds} rounds per size, variants interleaved (order rotating per round).",
        "",
        "| size | variant | steps/s median | steps/s per round | reset s median | 1-min load during |",
        "|---|---|---|---|---|---|",
    ]
    for result in results:
        load = f"{min(result['load']):.1f}-{max(result['load']):.1f}"
        for name, timing in result["timings"].items():
            per_round = " ".join(f"{v:.1f}" for v in timing["steps_per_s"])
            lines.append(f"| {result['size']}² | {name} | {statistics.median(timing['steps_per_s']):.1f} | "
                         f"{per_round} | {statistics.median(timing['reset_s']):.2f} | {load} |")  # fmt: skip
    lines += ["", "PSNR (dB, mean over every frame of every round; inf = identical frames):", "",
              "| size | pair | agentview | wrist |", "|---|---|---|---|"]  # fmt: skip
    for result in results:
        for pair, per_round in result["psnr"].items():
            cells = [statistics.fmean(r[camera] for r in per_round) for camera in CAMERAS]
            lines.append(f"| {result['size']}² | {pair} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    lines += ["", "States and success flags: equal step by step across the four variants in every round "
              "(checked by the script; it stops otherwise)."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 360])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="also write the Markdown here")
    args = parser.parse_args()
    if args.rounds < 1 or args.steps < 1:
        parser.error("--rounds and --steps must be at least 1")
    niceness = os.nice(0)  # what this run was started with, not what the docstring suggests
    command = (f"nice -n {niceness} " if niceness else "") + " ".join([".venv/bin/python bench/libero_speed.py",
                                                                      *sys.argv[1:]])
    results = [measure_size(size, args.rounds, args.steps, args.seed) for size in args.sizes]
    text = markdown(results, args, command)
    print(text, end="")
    if args.out:
        with open(args.out, "w") as out:
            out.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
