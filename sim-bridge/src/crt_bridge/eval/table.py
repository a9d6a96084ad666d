"""The paper's Table I from episode results: average success rate and relative Δ per corruption.

Δ is relative to the clean baseline *without* restoration, in percent, as in the paper
(π0.5: 90 % clean, 65 % under the centered square -> Δ = (65 - 90) / 90 = -27.78 %). The baseline
cell of the plain row has no Δ ("--"); the ``+ CRT`` row's baseline cell is clean frames through
the restorer. The higher SR of a column is bold, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

# The paper's five, in Table I's column order, with its headers.
PAPER_CORRUPTIONS = (
    ("centered-square", "Centered Square"),
    ("gaussian-noise:0.2", "Gaussian Noise"),
    ("horizontal-lines:0.5", "Horiz. Lines (0.5)"),
    ("horizontal-lines:0.2", "Horiz. Lines (0.2)"),
    ("water-drops", "Water Drops"),
)
CLEAN = "none"


@dataclass(frozen=True)
class Condition:
    """One evaluation condition: a corruption (``none`` = clean) seen raw or through the CRT."""

    corruption: str
    restored: bool
    # crt-node's gate for a restored condition: "always", or "detect" (a gated row).
    gate: str = "always"

    @property
    def name(self) -> str:
        base = "clean" if self.corruption == CLEAN else self.corruption
        if not self.restored:
            return base
        return f"{base}+crt" if self.gate == "always" else f"{base}+crt@{self.gate}"

    @property
    def input_key(self) -> str:
        if self.restored:
            return "robot/cam/restored"
        return "robot/cam/raw" if self.corruption == CLEAN else "robot/cam/corrupted"


def paper_conditions(corruptions: list[str] | None = None) -> list[Condition]:
    """clean, clean+crt, then each corruption without and with restoration (one reconfiguration of
    the corruption node per corruption)."""
    corruptions = corruptions if corruptions is not None else [spec for spec, _ in PAPER_CORRUPTIONS]
    out = [Condition(CLEAN, False), Condition(CLEAN, True)]
    for spec in corruptions:
        out += [Condition(spec, False), Condition(spec, True)]
    return out


def success_rate(episodes: list[dict]) -> float | None:
    """Percent of episodes with ``success``; None without episodes."""
    if not episodes:
        return None
    return 100.0 * sum(bool(e["success"]) for e in episodes) / len(episodes)


def delta(sr: float | None, baseline: float | None) -> float | None:
    """Relative change in percent, (sr - baseline) / baseline; None when undefined."""
    if sr is None or baseline is None or baseline == 0:
        return None
    return 100.0 * (sr - baseline) / baseline


def table_rows(rates: dict[str, float | None]) -> dict[str, list[tuple[float | None, float | None]]]:
    """``{condition name: SR}`` -> ``{"plain": [(SR, Δ) per column], "crt": [...]}``; columns are the
    baseline then the paper's five corruptions."""
    baseline = rates.get("clean")
    plain = [(baseline, None)]
    crt = [(rates.get("clean+crt"), delta(rates.get("clean+crt"), baseline))]
    for spec, _ in PAPER_CORRUPTIONS:
        plain.append((rates.get(spec), delta(rates.get(spec), baseline)))
        crt.append((rates.get(f"{spec}+crt"), delta(rates.get(f"{spec}+crt"), baseline)))
    return {"plain": plain, "crt": crt}


def _cell(value: float | None, bold: bool) -> str:
    if value is None:
        return "n/a"
    text = f"{value:.1f}%"
    return f"**{text}**" if bold else text


def _delta_cell(value: float | None, is_baseline: bool) -> str:
    if is_baseline:
        return "--"
    return "n/a" if value is None else f"{value:+.2f}%"


def markdown_table(rates: dict[str, float | None], *, benchmark: str, model: str,
                   gated: dict[str, float | None] | None = None) -> str:
    """Table I's layout: a ``model`` row and a ``model + CRT`` row, and, given the ``+crt`` rates of
    a run through crt-node's detect gate, a ``model + CRT (gated)`` row (Δ against the same clean
    baseline). The best SR of each column is bold."""
    rows = table_rows(rates)
    if gated is not None:
        gated_rows = table_rows({**gated, "clean": rates.get("clean")})
        rows["gated"] = gated_rows["crt"]
    headers = ["Baseline"] + [title for _, title in PAPER_CORRUPTIONS]
    lines = [
        "| Benchmark | Model | " + " | ".join(f"{h} SR | {h} Δ" for h in headers) + " |",
        "|---|---|" + "---:|---:|" * len(headers),
    ]
    labels = {"plain": model, "crt": f"{model} + CRT", "gated": f"{model} + CRT (gated)"}
    for key, label in labels.items():
        if key not in rows:
            continue
        cells = []
        for column, (sr, d) in enumerate(rows[key]):
            rivals = [rows[other][column][0] for other in rows if other != key]
            bold = sr is not None and all(rival is None or sr >= rival for rival in rivals)
            cells += [_cell(sr, bold), _delta_cell(d, key == "plain" and column == 0)]
        lines.append(f"| {benchmark} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def bar_plot(rates: dict[str, float | None], path, *, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = table_rows(rates)
    labels = ["Baseline"] + [title_ for _, title_ in PAPER_CORRUPTIONS]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for offset, key, name, color in ((-0.2, "plain", "policy", "#c44e52"), (0.2, "crt", "policy + CRT", "#4c72b0")):
        values = [sr if sr is not None else 0.0 for sr, _ in rows[key]]
        bars = ax.bar(x + offset, values, 0.4, label=name, color=color)
        ax.bar_label(bars, fmt="%.0f", fontsize=7)
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
