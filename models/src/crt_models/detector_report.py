"""What a detector's scores say: false-positive and detection rates, the calibrated threshold, and
the held-out report (per corruption, per scene, per render style, with 95 % intervals).

The threshold is chosen on the dev split (:func:`calibrate`) and only reported on the test split:
a threshold picked where it is judged would flatter it.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from crt_models.detector_data import CLEAN, Sample

# The highest false-positive rate on dev clean frames a calibrated threshold may give.
TARGET_FPR = 0.005
# Never below this: a threshold under 0.5 calls frames corrupted the detector thinks more likely clean.
MIN_THRESHOLD = 0.5
RESTORE = "restore (must detect)"


def rates(samples: list[Sample], scores: list[float], threshold: float) -> dict:
    """False-positive rate on clean frames, detection per restore spec, and the share of each
    pass-through spec's frames the gate would restore."""
    flagged: dict[str, list[bool]] = defaultdict(list)
    for sample, score in zip(samples, scores, strict=True):
        flagged[sample.spec].append(score >= threshold)
    clean = flagged.pop(CLEAN, [])
    result = {"clean_n": len(clean), "false_positive_rate": float(np.mean(clean)) if clean else None}
    labels = {s.spec: s.target for s in samples}
    for spec in sorted(flagged):
        prefix = "detect" if labels[spec] == 1.0 else "restored"
        result[f"{prefix}:{spec}"] = float(np.mean(flagged[spec]))
    return result


def calibrate(clean_scores: list[list[float]], target_fpr: float = TARGET_FPR) -> float:
    """The lowest threshold (at least MIN_THRESHOLD) at which every list of clean scores (one per
    frame size) flags at most ``target_fpr`` of its frames."""
    threshold = MIN_THRESHOLD
    for scores in clean_scores:
        ordered = np.sort(np.asarray(scores))
        allowed = int(np.floor(target_fpr * len(ordered)))
        # Flagging means score >= threshold: sit just above the (allowed + 1)-th highest score.
        if allowed < len(ordered):
            threshold = max(threshold, float(np.nextafter(ordered[len(ordered) - 1 - allowed], 1.0)))
    return min(threshold, 1.0)


def _interval(k: int, n: int) -> str:
    from crt_bridge.eval.stats import wilson

    low, high = wilson(k, n)
    return f"{k}/{n} = {k / n:.3f} [{low:.3f}, {high:.3f}]"


def held_out_table(samples: list[Sample], scores: list[float], threshold: float, title: str) -> tuple[str, dict]:
    """Markdown tables and their numbers: clean frames by render style and by task, each restore
    spec's detection, each pass-through spec's restored share; 95 % Wilson intervals."""
    numbers: dict = {"threshold": threshold}
    scored = [(s, score >= threshold) for s, score in zip(samples, scores, strict=True)]

    def counts(select) -> tuple[int, int]:
        hits = [f for s, f in scored if select(s)]
        return sum(hits), len(hits)

    lines = [f"### {title}", "", f"Threshold {threshold:.4f} (calibrated on the dev split).", ""]
    held = [s for s in samples if not s.loop_style]
    loop = [s for s in samples if s.loop_style]
    for name, part in (("held-out render styles", held), ("the closed loop's render style", loop)):
        if not part:
            continue
        styles = sorted({s.style for s in part})
        lines += [f"Clean frames, {name} ({', '.join(styles)}): false positives", "",
                  "| scene | false positives | |", "|---|---|---|"]
        lp = part[0].loop_style
        for task in sorted({s.task for s in part}):
            k, n = counts(lambda s, t=task, lp=lp: s.loop_style == lp and s.spec == CLEAN and s.task == t)
            lines.append(f"| {task} | {_interval(k, n)} | {'**over 5 %**' if k > 0.05 * n else ''} |")
            numbers.setdefault("fpr_by_task", {}).setdefault(name, {})[task] = [k, n]
        for style in styles:
            k, n = counts(lambda s, st=style, lp=lp: s.loop_style == lp and s.spec == CLEAN and s.style == st)
            lines.append(f"| all, {style} | {_interval(k, n)} | |")
            numbers.setdefault("fpr_by_style", {})[style] = [k, n]
        lines.append("")
    lines += ["Corrupted frames (held-out styles): detection of what the CRT restores, and the share of "
              "other corruptions the gate restores", "", "| corruption | gate restores | label |", "|---|---|---|"]
    restore_first = lambda part: lambda spec: (held_label(part, spec) != RESTORE, spec)  # noqa: E731
    for spec in sorted({s.spec for s in held if s.spec != CLEAN}, key=restore_first(held)):
        k, n = counts(lambda s, sp=spec: (not s.loop_style) and s.spec == sp)
        label = held_label(held, spec)
        lines.append(f"| {spec} | {_interval(k, n)} | {label} |")
        numbers.setdefault("restored_share", {})[spec] = [k, n, label]
    for spec in sorted({s.spec for s in loop if s.spec != CLEAN}, key=restore_first(loop)):
        k, n = counts(lambda s, sp=spec: s.loop_style and s.spec == sp)
        lines.append(f"| {spec}, closed loop's style | {_interval(k, n)} | {held_label(loop, spec)} |")
        numbers.setdefault("restored_share_loop_style", {})[spec] = [k, n]
    return "\n".join(lines) + "\n", numbers


def held_label(samples: list[Sample], spec: str) -> str:
    target = next(s.target for s in samples if s.spec == spec)
    return RESTORE if target == 1.0 else "pass through"
