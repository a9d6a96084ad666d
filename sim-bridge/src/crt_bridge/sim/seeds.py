"""Which scene seeds are for what: the one rule that keeps the test scenes unseen.

A scene seed picks the object and goal placements a simulator draws (Meta-World: the seed of
``MT1(task, seed)``, whose 50 variations are that seed's scenes). The ranges:

- **training** (0-499): demonstrations, paired sets, anything a model is fitted on;
- **dev** (500-999): checkpoint selection, tuning, the dev protocols — looked at freely;
- **test** (1000-1999): the test protocols only, run once per shipped (policy, CRT) pair.

Data collectors call :func:`refuse_test_seed`, so no training set can hold a test scene.
"""

from __future__ import annotations

TRAINING_SEEDS = range(0, 500)
DEV_SEEDS = range(500, 1000)
TEST_SEEDS = range(1000, 2000)
PURPOSES = {"dev": DEV_SEEDS, "test": TEST_SEEDS}


class ReservedSeedRefused(ValueError):
    """A data collector was asked for a seed the test protocols reserve."""


def refuse_test_seed(seed: int, who: str) -> None:
    """Raises :class:`ReservedSeedRefused` when ``seed`` is a test scene seed."""
    if seed in TEST_SEEDS:
        raise ReservedSeedRefused(
            f"{who}: seed {seed} is reserved for the test protocols ({TEST_SEEDS.start}-{TEST_SEEDS.stop - 1}); "
            f"collect from the training seeds ({TRAINING_SEEDS.start}-{TRAINING_SEEDS.stop - 1})"
        )
