"""Two ``crt-eval`` runs of the same scenes, paired episode by episode: does a second way of running
a condition give the same outcomes, and at what cost per step?

    python -m crt_bridge.eval.compare RUN_A RUN_B [--pair A_CONDITION=B_CONDITION ...]

Either run may be an ad-hoc one or a protocol run (its ``episodes.jsonl``; two protocol runs pair
when one drew the other's scenes, ``scene_draw``, and the scene hashes must then agree).
Without ``--pair``, every ``X+crt`` condition of A is paired with ``X`` of B: the shape of the
in-process comparison (A restores on the bus through crt-node, B runs the corrupted frames into a
policy that carries ``CrtRestoreStep``; see ``results/lerobot-step/``). Prints markdown: per pair
``k/n`` for both with Wilson intervals, how many episodes agree, the exact McNemar p of the
disagreements, the steps each episode took, how many pairs ran on one host's numerics
(``crt_bridge.eval.host``: pairs across hosts may differ by rounding alone), and the sim-to-action
loop latency of both runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from crt_bridge.eval.stats import paired, wilson


def _conditions(run: Path) -> dict[str, dict]:
    """A run's conditions by name: an ad-hoc run's from results.json, a protocol run's from its
    episode log (no per-condition latency summary there: each episode carries its own)."""
    results = json.loads((run / "results.json").read_text())
    if "conditions" in results:
        return {c["name"]: c for c in results["conditions"]}
    by_name: dict[str, list[dict]] = {}
    for line in (run / "episodes.jsonl").read_text().splitlines():
        if line.strip():
            episode = json.loads(line)
            by_name.setdefault(episode["condition"], []).append(episode)
    return {name: {"name": name, "episodes": episodes, "latency": [],
                   "steps_per_s": sum(e["steps"] for e in episodes) / max(sum(e["wall_s"] for e in episodes), 1e-9)}
            for name, episodes in by_name.items()}


def _outcomes(condition: dict) -> dict[tuple, dict]:
    return {(e["task"], e["episode"]): e for e in condition["episodes"]}


def _other_scenes(a: dict, b: dict) -> bool:
    """Two episode records that both name their scene, and name different ones."""
    return "scene_hash" in a and "scene_hash" in b and a["scene_hash"] != b["scene_hash"]


def _same_host(pairs: list[tuple[dict, dict]]) -> str:
    """How many pairs both ran on one host; n/a where either record names none (older logs)."""
    if any("host" not in a or "host" not in b for a, b in pairs):
        return "n/a"
    return f"{sum(a['host'] == b['host'] for a, b in pairs)}/{len(pairs)}"


def _loop(condition: dict) -> dict:
    return next((row for row in condition["latency"] if row["segment"] == "loop"), {})


def default_pairs(a: dict[str, dict], b: dict[str, dict]) -> list[tuple[str, str]]:
    return [(name, name.removesuffix("+crt")) for name in a if name.endswith("+crt") and name.removesuffix("+crt") in b]


def compare(run_a: Path, run_b: Path, pairs: list[tuple[str, str]] | None = None) -> str:
    a, b = _conditions(run_a), _conditions(run_b)
    pairs = pairs or default_pairs(a, b)
    if not pairs:
        raise SystemExit(f"no conditions to pair between {run_a} ({sorted(a)}) and {run_b} ({sorted(b)})")
    lines = [f"# {run_a.name} against {run_b.name}, paired by scene", "",
             f"| {run_a.name} | {run_b.name} | k/n {run_a.name} | k/n {run_b.name} | same outcome | "
             "same steps | McNemar p | same host | loop p50 / p99 ms | steps/s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for name_a, name_b in pairs:
        ea, eb = _outcomes(a[name_a]), _outcomes(b[name_b])
        common = sorted(set(ea) & set(eb))
        if len(common) != len(ea) or len(common) != len(eb):
            raise SystemExit(f"{name_a} and {name_b} did not run the same episodes")
        if any(_other_scenes(ea[k], eb[k]) for k in common):
            raise SystemExit(f"{name_a} and {name_b} number their episodes alike but ran other scenes: not paired")
        test = paired({k: ea[k]["success"] for k in common}, {k: eb[k]["success"] for k in common})
        same = sum(ea[k]["success"] == eb[k]["success"] for k in common)
        same_steps = sum(ea[k]["steps"] == eb[k]["steps"] for k in common)
        cells = []
        for episodes in (ea, eb):
            k = sum(episodes[key]["success"] for key in common)
            low, high = wilson(k, len(common))
            cells.append(f"{k}/{len(common)} ({100 * low:.0f}-{100 * high:.0f} %)")
        loops = [_loop(a[name_a]), _loop(b[name_b])]
        latency = " vs ".join(f"{row['p50_ms']:.1f} / {row['p99_ms']:.1f}" if row else "n/a" for row in loops)
        rate = " vs ".join(f"{c['steps_per_s']:.1f}" for c in (a[name_a], b[name_b]))
        lines.append(f"| {name_a} | {name_b} | {cells[0]} | {cells[1]} | {same}/{len(common)} | "
                     f"{same_steps}/{len(common)} | {test.p:.3g} | {_same_host([(ea[k], eb[k]) for k in common])} | "
                     f"{latency} | {rate} |")
    lines += ["", "Loop: from the simulator publishing a step's frame to its action arriving back (crt-eval's "
              "`loop` segment); steps/s: a condition's steps over its wall time. Same host: pairs that both ran "
              "under one machine's numerics (n/a: a log from before hosts were recorded)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m crt_bridge.eval.compare", description=__doc__.split("\n\n")[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    p.add_argument("--pair", action="append", default=[], metavar="A_CONDITION=B_CONDITION")
    args = p.parse_args(argv)
    pairs = [tuple(item.split("=", 1)) for item in args.pair] or None
    print(compare(args.run_a, args.run_b, pairs), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
