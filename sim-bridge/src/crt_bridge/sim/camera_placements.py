"""Where Meta-World's cameras stand: a name per placement, read by the simulator, the CLIs and
the protocol files. Nothing here imports MuJoCo, so a parser or a protocol loader may use it.

- ``metaworld``: the XML's own poses.
- ``lerobot``: LeRobot's Meta-World env (``lerobot.envs.metaworld``, the one SmolVLA's MT50 numbers
  come from) moves corner2 to (0.75, 0.075, 0.7), nearer the table, orientation unchanged.
"""

from __future__ import annotations

DEFAULT_PLACEMENT = "metaworld"
CAMERA_PLACEMENTS: dict[str, dict[str, tuple[float, float, float]]] = {
    "metaworld": {},
    "lerobot": {"corner2": (0.75, 0.075, 0.7)},
}
