"""Which scene seeds are for what: the one rule that keeps the test scenes unseen.

A scene seed picks the object and goal placements a simulator draws (Meta-World: the seed of
``MT1(task, seed)``, whose 50 variations are that seed's scenes; LIBERO: the fixtures' placement).
The ranges:

- **training** (0-499): demonstrations, paired sets, anything a model is fitted on;
- **dev** (500-999): checkpoint selection, tuning, the dev protocols — looked at freely;
- **test** (1000-1999): the test protocols only, run once per shipped (policy, CRT) pair.

LIBERO's scenes are also its suite's 50 init states per task (where every object and the robot
start), split the same way:

- **training** (init states 0-29): demonstrations;
- **dev** (30-34): checkpoint selection, tuning;
- **test** (35-49): the test protocols only.

Data collectors call :func:`refuse_test_seed` (and, for LIBERO, :func:`refuse_test_init_state`),
so no training set can hold a test scene.
"""

from __future__ import annotations

TRAINING_SEEDS = range(0, 500)
DEV_SEEDS = range(500, 1000)
TEST_SEEDS = range(1000, 2000)
PURPOSES = {"dev": DEV_SEEDS, "test": TEST_SEEDS}

# LIBERO ships 50 init states per task (``get_task_init_states``).
LIBERO_INIT_STATES = 50
TRAINING_INIT_STATES = range(0, 30)
DEV_INIT_STATES = range(30, 35)
TEST_INIT_STATES = range(35, LIBERO_INIT_STATES)
# The init states each purpose's LIBERO episodes start from.
INIT_STATES_OF = {"train": TRAINING_INIT_STATES, "dev": DEV_INIT_STATES, "test": TEST_INIT_STATES}


class ReservedSeedRefused(ValueError):
    """A data collector was asked for a seed (or a LIBERO init state) the test protocols reserve."""


def refuse_test_seed(seed: int, who: str) -> None:
    """Raises :class:`ReservedSeedRefused` when ``seed`` is a test scene seed."""
    if seed in TEST_SEEDS:
        raise ReservedSeedRefused(
            f"{who}: seed {seed} is reserved for the test protocols ({TEST_SEEDS.start}-{TEST_SEEDS.stop - 1}); "
            f"collect from the training seeds ({TRAINING_SEEDS.start}-{TRAINING_SEEDS.stop - 1})"
        )


def refuse_test_init_state(init_state: int, who: str) -> None:
    """Raises :class:`ReservedSeedRefused` when ``init_state`` is one of LIBERO's test init states."""
    if init_state in TEST_INIT_STATES:
        raise ReservedSeedRefused(
            f"{who}: LIBERO init state {init_state} is reserved for the test protocols "
            f"({TEST_INIT_STATES.start}-{TEST_INIT_STATES.stop - 1}); collect from the training init states "
            f"({TRAINING_INIT_STATES.start}-{TRAINING_INIT_STATES.stop - 1})"
        )


def purpose_of(seed: int) -> str:
    """The range a scene seed lies in: ``train``, ``dev`` or ``test``."""
    for purpose, seeds in (("train", TRAINING_SEEDS), ("dev", DEV_SEEDS), ("test", TEST_SEEDS)):
        if seed in seeds:
            return purpose
    raise ValueError(f"scene seed {seed} is outside every range ({TRAINING_SEEDS.start}-{TEST_SEEDS.stop - 1})")


def libero_scene(purpose: str, seed: int, episode: int) -> tuple[int, int]:
    """A task's ``episode``-th LIBERO scene of a purpose: ``(seed, v)`` with ``v = states[i] + 50 * pass``,
    ``(pass, i) = divmod(episode, len(states))`` over the purpose's init states.

    ``LiberoSim.reset`` reads a scene ``(s, v)`` as init state ``v % 50`` and the fixture placement
    drawn from ``(s, v)``: so the first pass starts from each of the purpose's init states once, and
    an episode past it is a known start with the fixtures elsewhere; ``v`` being one-to-one with the
    episode, no two episodes share a scene."""
    states = INIT_STATES_OF[purpose]
    passes, index = divmod(episode, len(states))
    return seed, states[index] + LIBERO_INIT_STATES * passes
