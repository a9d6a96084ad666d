"""Does the fast yardstick predict the slow one? Action fidelity (open loop, a minute) against
closed-loop success (a protocol run, hours), across (restorer, corruption) cells.

    python -m crt_bridge.eval.proxy results/action-fidelity/fidelity.json results/metaworld-pixel-dev

A cell is a corruption (or clean frames) seen through a restorer: unrestored (``identity`` in the
fidelity table, the plain condition in the loop) or through the CRT (``crt``, the ``+crt``
condition; ``--crt NAME`` names the fidelity table's column for the loop's CRT when it was scored
under another name, e.g. ``--model near=models/metaworld.onnx``). The report is Spearman's rank
correlation between fidelity and success rate over the cells, with a 95 % interval from resampling
the protocol's scenes (the closed loop is the noisy side: every cell is re-estimated on the same
resampled scenes, so their pairing is kept).
A good proxy correlates negatively (low fidelity, high success).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

CLEAN_ROW = "none (clean frames)"
UNRESTORED = "identity"
CRT_SUFFIX = "+crt"


def same_spec(condition: str, label: str) -> bool:
    """A protocol's spec against the fidelity table's canonical one (defaults spelled out there)."""
    return condition == label or (":" not in condition and label.startswith(condition + ":"))


def cells(fidelity: dict, episodes: list[dict], crt: str = "crt") -> list[dict]:
    """(condition name, fidelity, {(task, episode): success}) for every cell both sides have; ``crt``
    is the fidelity column that scored the loop's CRT."""
    outcomes: dict[str, dict] = {}
    for record in episodes:
        outcomes.setdefault(record["condition"], {})[(record["task"], record["episode"])] = bool(record["success"])
    out = []
    for label, methods in fidelity.items():
        for method, suffix in ((UNRESTORED, ""), (crt, CRT_SUFFIX)):
            value = methods.get(method, {}).get("action_fidelity")
            if value is None:
                continue
            base = "clean" if label == CLEAN_ROW else next(
                (c for c in outcomes if "+crt" not in c and c != "clean" and same_spec(c, label)), None)
            if base is None or base + suffix not in outcomes:
                continue
            out.append({"condition": base + suffix, "fidelity": value, "outcomes": outcomes[base + suffix]})
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rho with average ranks for ties (nan when either side is constant)."""
    def ranks(values: np.ndarray) -> np.ndarray:
        order = values.argsort(kind="stable")
        ranked = np.empty(len(values))
        ranked[order] = np.arange(len(values))
        for value in np.unique(values):
            tied = values == value
            ranked[tied] = ranked[tied].mean()
        return ranked

    rx, ry = ranks(np.asarray(x, float)), ranks(np.asarray(y, float))
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def study(fidelity: dict, episodes: list[dict], resamples: int = 2000, seed: int = 0, crt: str = "crt") -> dict:
    """Spearman's rho of fidelity against success over the cells, with its scene-bootstrap interval."""
    table = cells(fidelity, episodes, crt)
    if len(table) < 3:
        raise ValueError(f"only {len(table)} cells are on both sides: nothing to correlate")
    scenes = sorted(set.intersection(*(set(c["outcomes"]) for c in table)))
    values = np.array([c["fidelity"] for c in table])
    success = np.array([[c["outcomes"][s] for s in scenes] for c in table], dtype=float)
    rho = spearman(values, success.mean(1))
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(resamples):
        picked = rng.integers(len(scenes), size=len(scenes))
        draws.append(spearman(values, success[:, picked].mean(1)))
    draws = np.array([d for d in draws if not np.isnan(d)])
    low, high = np.percentile(draws, [2.5, 97.5]) if len(draws) else (float("nan"), float("nan"))
    return {"rho": rho, "ci95": [float(low), float(high)], "cells": len(table), "scenes": len(scenes),
            "table": [{"condition": c["condition"], "fidelity": round(c["fidelity"], 4),
                       "success_rate": round(float(success[i].mean()), 4)} for i, c in enumerate(table)]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-proxy-check", description=__doc__.split("\n\n")[0])
    parser.add_argument("fidelity", type=Path, help="crt-eval-restore --policy ... --json FILE")
    parser.add_argument("protocol_run", type=Path, help="a crt-eval --protocol output folder")
    parser.add_argument("--crt", default="crt", help="the fidelity table's name for the CRT the protocol ran "
                        "(crt-eval-restore's --model NAME=...; default: crt)")
    parser.add_argument("--json", type=Path, help="write the study here")
    args = parser.parse_args(argv)
    fidelity = json.loads(args.fidelity.read_text())["results"]
    if not any(args.crt in methods for methods in fidelity.values()):
        names = sorted({m for methods in fidelity.values() for m in methods} - {UNRESTORED})
        print(f"crt-proxy-check: {args.fidelity} has no {args.crt!r} column (it has {names}): pass --crt NAME",
              file=sys.stderr)
        return 2
    episodes = [json.loads(line) for line in (args.protocol_run / "episodes.jsonl").read_text().splitlines() if line]
    try:
        result = study(fidelity, episodes, crt=args.crt)
    except ValueError as err:
        print(f"crt-proxy-check: {err}", file=sys.stderr)
        return 2
    print("| condition | action fidelity | closed-loop SR |\n|---|---:|---:|")
    for row in sorted(result["table"], key=lambda r: r["fidelity"]):
        print(f"| {row['condition']} | {row['fidelity']:.3f} | {100 * row['success_rate']:.1f} % |")
    print(f"\nSpearman rho = {result['rho']:.2f} (95 % scene-bootstrap interval {result['ci95'][0]:.2f} to "
          f"{result['ci95'][1]:.2f}) over {result['cells']} cells, {result['scenes']} scenes each")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
