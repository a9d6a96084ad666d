"""The statistics every table cell carries: a Wilson 95 % interval for k/n, and the exact McNemar
test for two conditions run on the same scenes (paired episode by episode).

Exact where it matters: at 50-150 episodes a cell, normal approximations mislead, and a paired
design needs a paired test (only the discordant episodes carry information).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Z95 = 1.959963984540054  # the two-sided 95 % quantile of the standard normal


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n, as (low, high) in [0, 1]."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def mcnemar_exact(gained: int, lost: int) -> float:
    """Two-sided exact McNemar p: under no difference, each discordant pair is a fair coin."""
    discordant = gained + lost
    if discordant == 0:
        return 1.0
    tail = sum(math.comb(discordant, i) for i in range(min(gained, lost) + 1)) / 2**discordant
    return min(1.0, 2 * tail)


@dataclass(frozen=True)
class Paired:
    """Condition B against condition A on the episodes both ran."""

    n: int
    gained: int  # failed under A, succeeded under B
    lost: int  # succeeded under A, failed under B

    @property
    def p(self) -> float:
        return mcnemar_exact(self.gained, self.lost)


def paired(a: dict, b: dict) -> Paired:
    """``a``, ``b``: {(task, episode): success}; compares them on the episodes both hold."""
    common = sorted(set(a) & set(b))
    gained = sum(1 for key in common if b[key] and not a[key])
    lost = sum(1 for key in common if a[key] and not b[key])
    return Paired(len(common), gained, lost)
