"""Stand-ins for the collector's rollout tests (``test_vla_gripper_lag``, ``test_vla_drift``): a
simulator without physics and a scripted expert that closes and opens on fixed steps."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TASK = "libero_10/7"
OPEN, CLOSE = -1.0, 1.0


@dataclass
class Obs:
    state: np.ndarray
    images: dict = field(default_factory=dict)
    success: bool = False
    truncated: bool = False


class Sim:
    """No physics: the state counts the steps, and every executed action is kept."""

    task, instruction, cameras = TASK, "put both in the basket", ()

    def __init__(self):
        self.executed: list[np.ndarray] = []

    def reset(self, episode, scene=None):
        return Obs(np.zeros(9, dtype=np.float32))

    def step(self, action):
        self.executed.append(np.array(action))
        return Obs(np.full(9, len(self.executed), dtype=np.float32))


class Script:
    """An expert that closes at its 3rd step and opens at its 8th; it counts how often it is
    stepped, and it waits with its last command, as the LIBERO expert does."""

    def __init__(self):
        self.stepped = 0
        self.waited = 0
        self.gripper = OPEN

    def action(self, task, state, episode, step):
        self.gripper = CLOSE if 3 <= self.stepped < 8 else OPEN
        self.stepped += 1
        return np.array([0.1, 0, 0, 0, 0, 0, self.gripper], dtype=np.float32)

    def waiting(self, task, state, episode, step):
        self.waited += 1
        return np.array([0, 0, 0, 0, 0, 0, self.gripper], dtype=np.float32)
