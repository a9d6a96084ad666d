"""A protocol run's table beside the paper's Table I.

    python -m crt_bridge.eval.paper results/metaworld-pixel-test --row "SmolVLA Meta-World"
    python -m crt_bridge.eval.paper results/libero3-chunk10-test --row "pi0.5 LIBERO-10" --row "SmolVLA LIBERO-10"

The paper (the spec this project builds) reports average success per condition, without and with
the CRT, for pi0.5 and SmolVLA on LIBERO-10 and SmolVLA on Meta-World MT50. Its numbers are copied
here once, from its Table I; ours are read from the run's ``results.json``. Ratios are SR/SR(clean),
the quantity the paper's claim is about (its Δ column is that ratio minus one).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

CONDITIONS = ("clean", "centered-square", "gaussian-noise:0.2", "horizontal-lines:0.5", "horizontal-lines:0.2",
              "water-drops")
# Table I, success %: condition -> (without CRT, with CRT).
TABLE_I = {
    "pi0.5 LIBERO-10": {"clean": (90.0, 89.0), "centered-square": (65.0, 89.0), "gaussian-noise:0.2": (87.0, 79.0),
                        "horizontal-lines:0.5": (2.0, 87.0), "horizontal-lines:0.2": (62.0, 89.0),
                        "water-drops": (68.0, 87.0)},
    "SmolVLA LIBERO-10": {"clean": (43.0, 33.0), "centered-square": (16.0, 11.0), "gaussian-noise:0.2": (13.0, 4.0),
                          "horizontal-lines:0.5": (0.0, 3.0), "horizontal-lines:0.2": (1.0, 15.0),
                          "water-drops": (11.0, 15.0)},
    "SmolVLA Meta-World": {"clean": (58.0, 47.0), "centered-square": (33.0, 40.6), "gaussian-noise:0.2": (27.6, 34.6),
                           "horizontal-lines:0.5": (20.6, 32.2), "horizontal-lines:0.2": (20.0, 41.4),
                           "water-drops": (40.0, 43.34)},
}


def beside(results: dict, *rows: str) -> str:
    """Markdown: per condition, ours (SR % and SR/SR(clean), without / with CRT, the McNemar p) and
    each named paper row's (LIBERO has two: pi0.5 and SmolVLA)."""
    ours = {cell["name"]: cell for cell in results["summary"]}
    head = ("| condition | ours: unrestored | ours: +CRT | ours: +CRT, detect gate | McNemar p (+CRT) | "
            + " | ".join(f"{row}: unrestored | {row}: +CRT" for row in rows) + " |")
    lines = [head, "|---|---|---|---|---:|" + "---|---|" * len(rows)]

    def cell(name: str) -> str:
        if name not in ours or ours[name]["n"] == 0:
            return "--"
        c = ours[name]
        return f"{100 * c['success_rate']:.1f} % ({c['k']}/{c['n']}; ×{c['ratio_to_clean']:.2f})"

    def theirs(row: str, condition: str) -> str:
        clean = TABLE_I[row]["clean"][0]
        return " | ".join(f"{rate:.1f} % (×{rate / clean:.2f})" for rate in TABLE_I[row][condition])

    for condition in CONDITIONS:
        restored = f"{condition}+crt"
        test = ours.get(restored, {}).get("vs")
        p = "--" if test is None else f"{test['mcnemar_p']:.2g}" + (" *" if test["significant"] else "")
        papers = " | ".join(theirs(row, condition) for row in rows)
        lines.append(f"| {condition} | {cell(condition)} | {cell(restored)} | {cell(restored + '@detect')} | {p} | "
                     f"{papers} |")
    lines += ["", "×: SR/SR(clean), each side against its own clean unrestored row. *: exact McNemar p < 0.05, "
              "paired by scene, against the same corruption unrestored."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m crt_bridge.eval.paper", description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a protocol run's output folder (its results.json)")
    p.add_argument("--row", choices=sorted(TABLE_I), action="append",
                   help="a Table I row to set beside ours (repeatable; default: SmolVLA Meta-World)")
    args = p.parse_args(argv)
    print(beside(json.loads((args.run / "results.json").read_text()), *(args.row or ["SmolVLA Meta-World"])), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
