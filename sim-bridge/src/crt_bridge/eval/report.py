"""A protocol run's numbers, from its episode log alone: results.json, table.md, table.png.

Every cell is ``k/n`` with its Wilson 95 % interval. Every ``+crt`` cell is compared with the same
corruption unrestored on the same scenes (exact McNemar: p, and how many episodes the CRT gained
and lost), and every cell carries SR(cell)/SR(clean), the ratio the paper's claim is about. One
function makes each output from the one before it, so a committed table is always what its JSON
says (a test holds them together).
"""

from __future__ import annotations

from pathlib import Path

from crt_bridge.eval.protocol import cameras_of
from crt_bridge.eval.stats import paired, wilson

ALPHA = 0.05


def _base(name: str) -> str:
    """The unrestored condition a restored one is compared with."""
    return name.split("+crt")[0]


def summarize(conditions: list[str], episodes: list[dict]) -> list[dict]:
    """One summary per condition, in protocol order, from the episode records."""
    by_condition: dict[str, dict] = {name: {} for name in conditions}
    goals: dict[str, dict[str, list[int]]] = {name: {} for name in conditions}
    for record in episodes:
        by_condition[record["condition"]][(record["task"], record["episode"])] = bool(record["success"])
        if record.get("goals"):
            tally = goals[record["condition"]].setdefault(record["task"], [0, 0])
            tally[0] += record["goals_met"]
            tally[1] += record["goals"]
    clean = by_condition.get("clean", {})
    clean_rate = sum(clean.values()) / len(clean) if clean else None
    out = []
    for name in conditions:
        outcomes = by_condition[name]
        k, n = sum(outcomes.values()), len(outcomes)
        low, high = wilson(k, n)
        row = {"name": name, "k": k, "n": n, "success_rate": k / n if n else None, "wilson95": [low, high],
               "ratio_to_clean": (k / n) / clean_rate if n and clean_rate else None,
               "per_task": _per_task(outcomes)}
        if goals[name]:  # simulators with goal predicates (LIBERO): how far the episodes got
            row["goals_per_task"] = dict(sorted(goals[name].items()))
        # The unrestored cell, unless this run left it to another (a protocol's unrestored = false):
        # there is nothing here to pair with then, and no test to print.
        if "+crt" in name and _base(name) in by_condition:
            against = _base(name)
            test = paired(by_condition[against], outcomes)
            row["vs"] = {"condition": against, "n": test.n, "gained": test.gained, "lost": test.lost,
                         "mcnemar_p": test.p, "significant": test.p < ALPHA}
        out.append(row)
    return out


def _per_task(outcomes: dict[tuple[str, int], bool]) -> dict[str, list[int]]:
    """task -> [k, n], tasks sorted."""
    tasks: dict[str, list[int]] = {}
    for (task, _), success in sorted(outcomes.items()):
        tally = tasks.setdefault(task, [0, 0])
        tally[0] += int(success)
        tally[1] += 1
    return tasks


def _gate_lines(results: dict, cameras: int) -> list[str]:
    """What the detect gate did in each gated condition: images it passed through unrestored, of
    those crt-node published (results written before crt-node's counts were recorded have none)."""
    by_condition = results.get("crt_node_by_condition", {})
    counts = {row["name"]: by_condition[row["name"]] for row in results["summary"]
              if row["name"].endswith("@detect") and row["name"] in by_condition}  # in the table's order
    if not counts:
        return []
    cells = []
    for name, row in counts.items():
        images = row["crt_frames_out"] * cameras
        share = f" ({100 * row['gate_passed_through'] / images:.1f} %)" if images else ""
        cells.append(f"{name} {row['gate_passed_through']} of {images}{share}")
    failed = sum(row["restore_failed"] for row in counts.values())
    return ["", f"Detect gate, images passed through unrestored: {'; '.join(cells)}. Restorations failed: "
                f"{failed}."]


def _host_lines(results: dict) -> list[str]:
    """The machines the episodes ran on (``crt_bridge.eval.host``), and the conditions split
    between machines: episodes paired across two machines may differ by rounding alone (logs
    from before hosts were recorded say nothing)."""
    hosts = results.get("hosts", {})
    if not hosts:
        return []
    unrecorded = results.get("episodes_without_host", 0)

    def named(host: str, entry: dict) -> str:
        extensions = ", ".join(entry.get("vector_extensions", [])) or "none listed"
        return f"`{host}` ({entry.get('cpu', 'not described')}; {extensions})"

    if len(hosts) == 1 and not unrecorded:
        host, entry = next(iter(hosts.items()))
        return ["", f"Host: every episode on one machine's numerics, {named(host, entry)}."]
    cells = [f"{named(h, e)}: {sum(e['episodes'].values())} episodes" for h, e in hosts.items()]
    if unrecorded:
        cells.append(f"not recorded: {unrecorded} episodes")
    split = sorted({c for e in hosts.values() for c in e["episodes"]
                    if sum(c in other["episodes"] for other in hosts.values()) > 1})
    return ["", f"Hosts: {'; '.join(cells)}. Episodes paired across hosts may differ by rounding alone"
                + (f"; conditions split between hosts: {', '.join(split)}." if split else ".")]


def _per_task_lines(summary: list[dict]) -> list[str]:
    """A task x condition table of k/n (results written before it was recorded have none)."""
    if not summary or any("per_task" not in row for row in summary):
        return []
    return _task_table(summary, "per_task", "Per task (k/n):")


def _goal_lines(summary: list[dict]) -> list[str]:
    """A task x condition table of goal predicates met at the episodes' ends, of all their goals
    (runs of simulators without goal predicates, and runs before they were recorded, have none)."""
    rows = [row for row in summary if "goals_per_task" in row]
    if not rows:
        return []
    return _task_table(rows, "goals_per_task", "Goal predicates met at the episodes' ends, of all their goals "
                                               "(how far the failures got):")


def _task_table(rows: list[dict], key: str, title: str) -> list[str]:
    """A task x condition markdown table of each row's ``key`` (task -> [count, of])."""
    tasks = sorted({task for row in rows for task in row[key]})
    lines = ["", title, "", "| task | " + " | ".join(row["name"] for row in rows) + " |",
             "|---|" + "---:|" * len(rows)]
    for task in tasks:
        cells = [("{}/{}".format(*row[key][task]) if task in row[key] else "--") for row in rows]
        lines.append(f"| {task.removeprefix('metaworld/')} | " + " | ".join(cells) + " |")
    return lines


def _percent(rate: float | None) -> str:
    return "--" if rate is None else f"{100 * rate:.1f}"


def markdown(results: dict) -> str:
    """table.md of a protocol run's results.json."""

    def placement_note(placement: str) -> str:  # the XML's own camera pose goes unsaid, as before the key
        return "" if placement == "metaworld" else f" ({placement} camera placement)"

    protocol = results["protocol"]
    cameras = ", ".join(f"`{c}`" for c in cameras_of(protocol))
    lines = [
        f"# {protocol['name']} ({protocol['purpose']} protocol)",
        "",
        f"Tasks: {', '.join(protocol['tasks'])}; {protocol['episodes_per_task']} distinct scenes per task "
        f"(scene seeds {protocol['scene_seeds']}); step cap {protocol['max_steps']} in every condition; "
        f"{protocol['size']}² {cameras}"
        f"{placement_note(protocol.get('camera_placement', 'metaworld'))}. Protocol sha256 "
        f"`{results['protocol_sha256'][:16]}`, git `{results['git_revision']}`.",
        "",
        "| condition | k/n | SR % | 95 % CI | SR / SR(clean) | vs unrestored: gained / lost | McNemar p "
        "| episodes/min |",
        "|---|---:|---:|---|---:|---|---:|---:|",
    ]
    throughput = results.get("episodes_per_minute", {})
    for row in results["summary"]:
        low, high = row["wilson95"]
        ratio = "--" if row["ratio_to_clean"] is None else f"{row['ratio_to_clean']:.2f}"
        vs, p = "", ""
        if "vs" in row:
            vs = f"+{row['vs']['gained']} / -{row['vs']['lost']} (of {row['vs']['n']})"
            p = f"{row['vs']['mcnemar_p']:.3g}" + (" **significant**" if row["vs"]["significant"] else "")
        rate = throughput.get(row["name"])
        lines.append(f"| {row['name']} | {row['k']}/{row['n']} | {_percent(row['success_rate'])} | "
                     f"{100 * low:.1f}-{100 * high:.1f} | {ratio} | {vs} | {p} | "
                     f"{'--' if rate is None else f'{rate:.1f}'} |")
    lines += ["", f"Significant: exact two-sided McNemar p < {ALPHA}, paired by scene. Timeouts: "
              f"{results['timeouts']} lockstep timeouts in {results['episodes']} episodes. Episodes/min: one "
              "condition's episodes over their wall time (simulation, bus, restoration and policy; this "
              "machine's 2 cores)."]
    lines += _gate_lines(results, len(cameras_of(protocol)))
    lines += _host_lines(results)
    lines += _per_task_lines(results["summary"])
    lines += _goal_lines(results["summary"])
    return "\n".join(lines) + "\n"


def bar_plot(results: dict, path: Path) -> None:
    """table.png: one bar per condition with its Wilson interval, grouped by corruption."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = results["summary"]
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(_base(row["name"]), []).append(row)
    fig, axis = plt.subplots(figsize=(max(6, 1.6 * len(groups)), 3.6))
    x, ticks, labels = 0.0, [], []
    colours = {"": "#888888", "+crt": "#3b6ea5", "+crt@detect": "#6aa84f"}
    for base, members in groups.items():
        start = x
        for row in members:
            kind = row["name"][len(base):]
            rate = row["success_rate"] or 0.0
            low, high = row["wilson95"]
            axis.bar(x, 100 * rate, width=0.8, color=colours.get(kind, "#999999"),
                     label=kind or "unrestored")
            # The interval holds the rate up to rounding (the Wilson bound at k = n is 1 - 1e-16).
            below, above = max(0.0, rate - low), max(0.0, high - rate)
            axis.errorbar(x, 100 * rate, yerr=[[100 * below], [100 * above]], color="black", capsize=3,
                          linewidth=1)
            x += 1
        ticks.append((start + x - 1) / 2)
        labels.append(base.replace("horizontal-lines", "lines").replace("gaussian-noise", "noise"))
        x += 0.6
    handles, names = axis.get_legend_handles_labels()
    unique = dict(zip(names, handles, strict=True))
    axis.legend(unique.values(), unique.keys(), fontsize=8)
    axis.set_xticks(ticks, labels, fontsize=8)
    axis.set_ylabel("success %")
    axis.set_ylim(0, 100)
    axis.set_title(f"{results['protocol']['name']}: success with 95 % intervals", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
