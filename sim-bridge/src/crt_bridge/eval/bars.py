"""A protocol run held against the CRT issue's closed-loop bars (issue #15).

    python -m crt_bridge.eval.bars results/metaworld-mt10near-crt-test

The bars, each a ratio to the run's own clean unrestored success:

- SR(corruption + CRT) / SR(clean) >= 0.9 for noise, both line densities and water drops, and
  >= 0.6 for the centered square;
- SR(clean + CRT through the detect gate) / SR(clean) >= 0.98;
- each "+CRT" gain significant (exact paired McNemar p < 0.05) where the unrestored cell is below
  0.9 x clean: a restored cell that only reaches its bar by the unrestored cell's own luck does not
  count.

Read from the run's ``results.json`` alone, so a verdict is always the table's. Where a bar is
missed it says by how many episodes, the first thing a reader asks.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

# corruption -> the least SR(+CRT)/SR(clean) that counts as restored.
RATIO_BARS = {"centered-square": 0.6, "gaussian-noise:0.2": 0.9, "horizontal-lines:0.5": 0.9,
              "horizontal-lines:0.2": 0.9, "water-drops": 0.9}
GATED_CLEAN_BAR = 0.98
# Below this share of clean, unrestored, the CRT's gain must also be significant (the summary's
# own verdict: report.py's exact McNemar at its alpha).
TEST_NEEDED_BELOW = 0.9
# k/n ratios such as 99/150 over 110/150 land a rounding error under 0.9: compare with this slack.
SLACK = 1e-9


@dataclass(frozen=True)
class Verdict:
    """One bar against one restored cell of a run."""

    cell: str  # the restored condition judged, e.g. "water-drops+crt"
    k: int
    n: int
    ratio: float
    bar: float
    needed: int  # successes this cell needs for its ratio bar, at its n and the run's clean rate
    unrestored: dict | None  # the unrestored cell's summary row, if the run has it
    test: dict | None  # the summary's paired test against the unrestored cell

    @property
    def test_required(self) -> bool:
        return self.unrestored is not None and self.unrestored["ratio_to_clean"] < TEST_NEEDED_BELOW - SLACK

    @property
    def ratio_met(self) -> bool:
        return self.k >= self.needed

    @property
    def test_met(self) -> bool:
        return not self.test_required or (self.test is not None and self.test["significant"])

    @property
    def met(self) -> bool:
        return self.ratio_met and self.test_met


def verdicts(results: dict, *, through_gate: bool = False) -> list[Verdict]:
    """Every bar this run has the cells for, in the issue's order. ``through_gate`` judges the
    corruptions' ``+crt@detect`` cells instead of the always-on ``+crt`` ones; the gated clean bar
    is judged either way. A bar whose cells the run lacks (or has not run yet) is left out."""
    cells = {row["name"]: row for row in results["summary"]}
    clean = cells.get("clean")
    if clean is None or not clean["n"]:
        raise ValueError("the run has no clean unrestored cell: every bar is a ratio to it")
    clean_rate = clean["k"] / clean["n"]
    suffix = "+crt@detect" if through_gate else "+crt"
    judged = [(corruption + suffix, bar, cells.get(corruption)) for corruption, bar in RATIO_BARS.items()]
    judged.append(("clean+crt@detect", GATED_CLEAN_BAR, clean))
    out = []
    for name, bar, unrestored in judged:
        row = cells.get(name)
        if row is None or not row["n"]:
            continue
        needed = math.ceil(bar * clean_rate * row["n"] - SLACK)
        out.append(Verdict(cell=name, k=row["k"], n=row["n"], ratio=row["ratio_to_clean"], bar=bar, needed=needed,
                           unrestored=unrestored, test=row.get("vs")))
    return out


def _fraction(row: dict) -> str:
    return f"{row['k']}/{row['n']} (×{row['ratio_to_clean']:.2f})"


def _test_cell(verdict: Verdict) -> str:
    if verdict.test is None:
        return "--"
    test = verdict.test
    text = f"+{test['gained']} / −{test['lost']}, p = {test['mcnemar_p']:.2g}"
    if not verdict.test_required:
        text += " (not required)"
    return text


def _met_cell(verdict: Verdict) -> str:
    if verdict.met:
        return "yes"
    misses = []
    if not verdict.ratio_met:
        short = verdict.needed - verdict.k
        misses.append(f"by {short} episode{'s' if short != 1 else ''}")
    if not verdict.test_met:
        misses.append("gain not significant")
    return "**no**, " + ", ".join(misses)


def markdown(results: dict, *, through_gate: bool = False) -> str:
    """The bars as a table, then how many are met."""
    clean = next(row for row in results["summary"] if row["name"] == "clean")
    judged = verdicts(results, through_gate=through_gate)
    lines = [f"SR(clean) = {clean['k']}/{clean['n']}. McNemar: exact, two-sided, paired by scene against the "
             f"same corruption unrestored; required where the unrestored cell is below {TEST_NEEDED_BELOW} × clean.",
             "",
             "| cell | unrestored | restored | SR/SR(clean) | bar | needs | McNemar (restored vs unrestored) | met |",
             "|---|---:|---:|---:|---:|---:|---|---|"]
    for v in judged:
        unrestored = "--" if v.unrestored is None else _fraction(v.unrestored)
        lines.append(f"| {v.cell} | {unrestored} | {v.k}/{v.n} | **{v.ratio:.2f}** | ≥ {v.bar} | {v.needed} | "
                     f"{_test_cell(v)} | {_met_cell(v)} |")
    lines += ["", f"{sum(v.met for v in judged)} of {len(judged)} bars met."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m crt_bridge.eval.bars", description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a protocol run's output folder (its results.json)")
    p.add_argument("--through-gate", action="store_true",
                   help="judge the corruptions' +crt@detect cells instead of the always-on +crt ones")
    args = p.parse_args(argv)
    print(markdown(json.loads((args.run / "results.json").read_text()), through_gate=args.through_gate), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
