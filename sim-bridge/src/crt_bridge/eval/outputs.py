"""What a run leaves in its folder: results.json, table.md, table.png, latency.*, and merges.

Every output comes from ``results.json`` through :func:`write_outputs`, so a table is always what
the JSON beside it says.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from crt_bridge.bus.hops import HopLatencies, write_report
from crt_bridge.eval.graph import EvalError
from crt_bridge.eval.restorer import totals
from crt_bridge.eval.table import bar_plot, markdown_table, success_rate
from crt_bridge.sim import is_libero


def gated_rates(folder: Path | None) -> dict[str, float | None] | None:
    """The ``+crt`` success rates of a run made with ``--gate detect``."""
    if folder is None:
        return None
    run = json.loads((folder / "results.json").read_text())
    if run.get("gate") != "detect":
        raise EvalError(f"{folder}/results.json was not run with --gate detect")
    return {c["name"]: c["success_rate"] for c in run["conditions"] if c["restored"]}


def write_outputs(out: Path, results: dict, latencies: HopLatencies, benchmark: str, label: str,
                  gated_from: Path | None = None) -> str:
    rates = {c["name"]: c["success_rate"] for c in results["conditions"]}
    table = markdown_table(rates, benchmark=benchmark, model=label, gated=gated_rates(gated_from))
    per_task = []
    for task in results["tasks"]:
        task_rates = {c["name"]: c["per_task"].get(task) for c in results["conditions"]}
        per_task.append(f"### {task}\n\n" + markdown_table(task_rates, benchmark=benchmark, model=label))
    conditions = "\n".join(
        f"| {c['name']} | {c['input_key']} | {c['success_rate']:.1f}% | {c['episodes_run']} | {c['timeouts']} | "
        f"{c['steps_per_s']:.1f} |" for c in results["conditions"]
    )
    text = (
        f"## Table I on this bus ({benchmark})\n\n{table}\n"
        f"SR = success rate over {results['episodes_per_task']} episodes x {len(results['tasks'])} tasks "
        f"(seed {results['seed']}); Δ relative to the clean baseline without restoration.\n\n"
        "| condition | policy input | SR | episodes | lockstep timeouts | steps/s |\n|---|---|---:|---:|---:|---:|\n"
        f"{conditions}\n\n## Per task\n\n" + "\n".join(per_task)
    )
    (out / "table.md").write_text(text)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    bar_plot(rates, out / "table.png", title=f"{label} on {benchmark}: clean / corrupted / restored")
    if latencies.messages:
        write_report(latencies, out)
    return table


def merge(folders: list[Path], out: Path, label: str, gated_from: Path | None = None) -> str:
    """One results.json/table from several runs of the same conditions over disjoint tasks (e.g. one
    crt-eval per task in parallel, each on its own bus); returns the table."""
    runs = [json.loads((folder / "results.json").read_text()) for folder in folders]
    names = [c["name"] for c in runs[0]["conditions"]]
    if any([c["name"] for c in run["conditions"]] != names for run in runs):
        raise EvalError("--merge: the runs do not have the same conditions")
    merged = {**runs[0], "command": [run["command"] for run in runs],
              "tasks": [t for run in runs for t in run["tasks"]], "conditions": []}
    for i in range(len(names)):
        parts = [run["conditions"][i] for run in runs]
        episodes = [e for part in parts for e in part["episodes"]]
        wall, steps = sum(p["wall_s"] for p in parts), sum(p["steps"] for p in parts)
        chains: Counter = Counter()
        for part in parts:
            chains.update(part["hop_chains"])
        merged["conditions"].append({
            **parts[0], "success_rate": success_rate(episodes), "episodes": episodes,
            "per_task": {k: v for p in parts for k, v in p["per_task"].items()}, "episodes_run": len(episodes),
            "timeouts": sum(p["timeouts"] for p in parts), "steps": steps, "wall_s": wall,
            "steps_per_s": steps / wall if wall else 0.0, "hop_chains": dict(chains),
            "latency": [row for p in parts for row in p["latency"]], **totals(parts),
        })
    merged.update(totals(merged["conditions"]))
    out.mkdir(parents=True, exist_ok=True)
    benchmark = "LIBERO-10" if is_libero(merged["tasks"][0]) else "Meta-World"
    table = write_outputs(out, merged, HopLatencies(), benchmark, label, gated_from)
    # Per-hop latency stays per run (each had its own bus and its own share of the CPU).
    sections = [f"## {folder.name} ({', '.join(run['tasks'])})\n\n" + (folder / "latency.md").read_text()
                for folder, run in zip(folders, runs, strict=True) if (folder / "latency.md").exists()]
    (out / "latency.md").write_text("# Per-hop latency, per run\n\n" + "\n".join(sections))
    gallery(folders, names, out / "frames.png")
    return table


def gallery(folders: list[Path], names: list[str], path: Path) -> None:
    """One row per run, one column per condition: the frame each policy saw (``--frames-step``)."""
    from PIL import Image, ImageDraw

    rows = [[folder / "frames" / f"{name.replace(':', '_')}-corner2.png" for name in names] for folder in folders]
    if not any(p.exists() for row in rows for p in row):
        return
    side, label = 120, 14
    sheet = Image.new("RGB", (side * len(names), (side + label) * len(rows) + label), "white")
    draw = ImageDraw.Draw(sheet)
    for c, name in enumerate(names):
        draw.text((c * side + 2, 1), name.replace("horizontal-lines", "lines").replace("gaussian-noise", "noise"),
                  fill="black")
    for r, row in enumerate(rows):
        for c, frame in enumerate(row):
            if frame.exists():
                sheet.paste(Image.open(frame).resize((side, side)), (c * side, label + r * (side + label)))
        draw.text((2, label + r * (side + label) + side), folders[r].name, fill="black")
    sheet.save(path)
