"""Process memory for the reliability tests: RSS from /proc/PID/status and a flatness judge.

Not a conftest (two conftest modules must not import each other): tests import it by name, as
pytest puts ``tests/`` on ``sys.path``.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass


def status_kib(pid: int, field: str = "VmRSS") -> int:
    """A ``kB`` field of ``/proc/PID/status``: ``VmRSS`` (resident now) or ``VmHWM`` (peak)."""
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise ValueError(f"/proc/{pid}/status has no {field}")


@dataclass
class Flatness:
    """How one RSS series behaved after warm-up."""

    baseline_kib: float
    min_kib: int
    max_kib: int
    samples: int
    tolerance: float

    @property
    def low(self) -> float:
        return self.min_kib / self.baseline_kib - 1

    @property
    def high(self) -> float:
        return self.max_kib / self.baseline_kib - 1

    @property
    def flat(self) -> bool:
        return -self.tolerance <= self.low and self.high <= self.tolerance

    def describe(self) -> str:
        return (
            f"baseline {self.baseline_kib / 1024:.1f} MiB, range {self.min_kib / 1024:.1f}.."
            f"{self.max_kib / 1024:.1f} MiB ({self.low:+.1%} / {self.high:+.1%}, limit ±{self.tolerance:.0%}), "
            f"{self.samples} samples"
        )


def flatness(
    series_kib: list[int], warmup_samples: int, tolerance: float = 0.05, baseline_samples: int = 5
) -> Flatness:
    """Judges a series sampled at a fixed period: the first ``warmup_samples`` are ignored; the
    baseline is the median of the next ``baseline_samples``; every later sample must stay within
    ``tolerance`` of it. A leak of a few percent over the run fails; allocator jitter does not."""
    window = series_kib[warmup_samples:]
    if len(window) < baseline_samples + 1:
        raise ValueError(f"{len(series_kib)} samples leave too few after a warm-up of {warmup_samples}")
    baseline = statistics.median(window[:baseline_samples])
    return Flatness(baseline, min(window), max(window), len(window), tolerance)
