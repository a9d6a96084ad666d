"""Evaluation protocols as files: what is run, on which scenes, with what, decided before running.

A protocol (``eval/protocols/*.toml``) names the benchmark's tasks, the scene seeds and how many
distinct scenes per task, one step cap for every condition, the conditions, and the policy and
CRT it is meant for with their SHA-256 (a node running anything else is refused). Its scenes are
drawn **without replacement** from its seeds: scene ``(seed, variation)`` is variation
``variation`` of ``MT1(task, seed)``; the protocol takes the first ``episodes_per_task`` of a
permutation of all its (seed, variation) pairs that is fixed by the protocol's name and the task
(or by ``scene_draw``: another protocol's name, to run that protocol's very scenes with another
policy or CRT, so that the two runs pair by scene).
A ``test`` protocol's seeds must lie in the test range, a ``dev`` one's in the dev range
(:mod:`crt_bridge.sim.seeds`).

On LIBERO (``benchmark = "libero"``, tasks named ``libero_10/<index>``) a scene is ``(seed,
init state)``: one of the suite's init states of the protocol's purpose (dev 30-34, test 35-49),
with the fixtures placed from ``seed``; both cameras by default, and the renderer's settings
(``render_quality``) named, since a policy learns the frames its demonstrations were rendered with.

    name = "metaworld-pixel-dev"
    purpose = "dev"                       # or "test"
    benchmark = "metaworld"
    tasks = ["button-press-topdown-v3", "handle-press-v3"]
    scene_seeds = [500]
    scene_draw = "metaworld-pixel-dev"    # optional; default: this protocol's name
    episodes_per_task = 20
    max_steps = 150
    size = 120
    camera = "corner2"
    camera_placement = "lerobot"          # optional, Meta-World only; default "metaworld"
                                          # (crt_bridge.sim.camera_placements)
    cameras = ["agentview", "wrist"]      # instead of camera: several (LIBERO's default: these two)
    render_quality = "fast"               # optional (crt_bridge.sim.RENDER_QUALITIES); default: the simulator's
    corruption_seed = 0
    corruptions = ["centered-square", "gaussian-noise:0.2", ...]   # default: the paper's five
    gated = true                          # also every +crt condition through crt-node's detect gate
    unrestored = false                    # optional: leave out the corrupted cells without the CRT
                                          # (another run on the same scenes has them; eval.compare pairs)
    [policy]
    path = "sim-bridge/checkpoints/metaworld-pixel"
    sha256 = "..."                        # crt_bridge.bus.health.directory_sha256 of the folder
    [crt]
    model = "models/metaworld.onnx"
    sha256 = "..."
    detector = "models/detector-metaworld.onnx"
    detector_sha256 = "..."
    threshold = 0.5
"""

from __future__ import annotations

import hashlib
import random
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from crt_bridge.eval.table import CLEAN, PAPER_CORRUPTIONS, Condition, paper_conditions
from crt_bridge.sim import RENDER_QUALITIES, is_libero
from crt_bridge.sim.camera_placements import CAMERA_PLACEMENTS, DEFAULT_PLACEMENT
from crt_bridge.sim.seeds import INIT_STATES_OF, PURPOSES

REPO = Path(__file__).resolve().parents[4]
VARIATIONS_PER_SEED = 50  # MT1 gives 50 object/goal placements per seed
BENCHMARKS = ("metaworld", "libero")
# LIBERO's scenes per seed: the init states the purpose may use (crt_bridge.sim.seeds).
LIBERO_CAMERAS = ["agentview", "wrist"]


class ProtocolError(ValueError):
    """The protocol file is not one that can be run; the message says what to fix."""


@dataclass(frozen=True)
class Scene:
    """One episode's scene: variation ``variation`` of the task's scenes under ``seed``."""

    seed: int
    variation: int


@dataclass(frozen=True)
class PlannedEpisode:
    task: str  # full name, e.g. metaworld/reach-v3
    episode: int  # the episode id: it seeds the corruption draws, the same in every condition
    scene: Scene


@dataclass(frozen=True)
class Protocol:
    name: str
    purpose: str
    benchmark: str
    tasks: list[str]
    scene_seeds: list[int]
    episodes_per_task: int
    max_steps: int
    size: int
    cameras: list[str]
    corruption_seed: int
    corruptions: list[str]
    gated: bool
    policy_path: Path
    policy_sha256: str
    model: Path | None  # None: the policy's own protocol (no [crt]), the clean condition alone
    model_sha256: str | None
    detector: Path | None
    detector_sha256: str | None
    threshold: float
    source: dict = field(repr=False)  # the file as parsed, for results.json
    sha256: str = ""  # of the file's bytes
    scene_draw: str = ""  # whose permutation of the scenes (default: the name)
    # Where Meta-World's camera stands (crt_bridge.sim.camera_placements); None on LIBERO.
    camera_placement: str | None = DEFAULT_PLACEMENT
    render_quality: str | None = None  # None: the simulator's default (crt_bridge.sim.make_simulator)
    unrestored: bool = True  # False: the corrupted cells without the CRT are left out

    def conditions(self) -> list[Condition]:
        """The paper's twelve (clean, clean+crt, each corruption without and with the CRT; without
        the unrestored corrupted cells when ``unrestored`` is off), then, when ``gated``, every +crt
        condition again through the detect gate; a protocol with no CRT runs the clean condition
        alone."""
        if self.model is None:
            return [Condition(CLEAN, False)]
        plain = [c for c in paper_conditions(self.corruptions)
                 if self.unrestored or c.restored or c.corruption == CLEAN]
        gated = [Condition(c.corruption, True, gate="detect") for c in plain if c.restored] if self.gated else []
        return plain + gated

    def episodes(self) -> list[PlannedEpisode]:
        """Every episode of every task, scenes distinct within a task."""
        planned = []
        for t_index, task in enumerate(self.tasks):
            pool = scene_pool(self.benchmark, self.purpose, self.scene_seeds)
            random.Random(f"{self.scene_draw or self.name}/{task}").shuffle(pool)
            for e in range(self.episodes_per_task):
                planned.append(PlannedEpisode(task, t_index * self.episodes_per_task + e, pool[e]))
        return planned


def scene_pool(benchmark: str, purpose: str, seeds: list[int]) -> list[Scene]:
    """Every scene a task may be given, in a fixed order: Meta-World's 50 variations of each seed,
    or LIBERO's init states of the protocol's purpose under each seed."""
    per_seed = INIT_STATES_OF[purpose] if benchmark == "libero" else range(VARIATIONS_PER_SEED)
    return [Scene(seed, v) for seed in seeds for v in per_seed]


def load(path: str | Path) -> Protocol:
    """Reads and checks a protocol file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ProtocolError(f"cannot read protocol {path}: {err}") from err

    def need(table: dict, key: str, kind, where: str = ""):
        if key not in table:
            raise ProtocolError(f"{path}: {where}{key} is missing")
        value = table[key]
        if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
            raise ProtocolError(f"{path}: {where}{key} must be {getattr(kind, '__name__', kind)}, not {value!r}")
        return value

    purpose = need(data, "purpose", str)
    if purpose not in PURPOSES:
        raise ProtocolError(f"{path}: purpose must be one of {', '.join(PURPOSES)}, not {purpose!r}")
    seeds = need(data, "scene_seeds", list)
    allowed = PURPOSES[purpose]
    if not seeds or any(not isinstance(s, int) or s not in allowed for s in seeds):
        raise ProtocolError(f"{path}: a {purpose} protocol's scene_seeds must lie in {allowed.start}-"
                            f"{allowed.stop - 1}, not {seeds}")
    if len(set(seeds)) != len(seeds):
        raise ProtocolError(f"{path}: scene_seeds repeats a seed: {seeds}")
    benchmark = need(data, "benchmark", str)
    if benchmark not in BENCHMARKS:
        raise ProtocolError(f"{path}: benchmark must be one of {', '.join(BENCHMARKS)}, not {benchmark!r}")
    tasks = need(data, "tasks", list)
    if benchmark == "metaworld":
        tasks = [f"metaworld/{t}" if "/" not in t else t for t in tasks]
    elif not all(isinstance(t, str) and is_libero(t) for t in tasks):
        raise ProtocolError(f"{path}: LIBERO tasks are named libero_10/<index>, not {tasks}")
    if not tasks or len(set(tasks)) != len(tasks):
        raise ProtocolError(f"{path}: tasks must be a non-empty list without repeats")
    per_task = need(data, "episodes_per_task", int)
    pool = len(scene_pool(benchmark, purpose, seeds))
    if not 1 <= per_task <= pool:
        what = ("init states" if benchmark == "libero" else "variations") + " per seed"
        raise ProtocolError(f"{path}: episodes_per_task must be 1-{pool} ({pool // len(seeds)} distinct {what}), "
                            f"not {per_task}")
    policy = need(data, "policy", dict)
    gated = bool(data.get("gated", False))
    if "crt" in data:
        crt = need(data, "crt", dict)
        corruptions = data.get("corruptions", [spec for spec, _ in PAPER_CORRUPTIONS])
        model, model_sha256 = REPO / need(crt, "model", str, "crt."), need(crt, "sha256", str, "crt.")
    else:
        # The policy's own protocol: what it reaches on clean frames, with nothing in its way.
        if data.get("corruptions") or gated or "unrestored" in data:
            raise ProtocolError(f"{path}: corruptions, gated and unrestored need a [crt] table (a protocol "
                                "without one runs the clean condition alone)")
        crt, corruptions, model, model_sha256 = {}, [], None, None
    scene_draw = data.get("scene_draw", "")
    if not isinstance(scene_draw, str):
        raise ProtocolError(f"{path}: scene_draw must be another protocol's name (a string), not {scene_draw!r}")
    if benchmark == "libero":
        if "camera_placement" in data:
            raise ProtocolError(f"{path}: camera_placement is a Meta-World setting; LIBERO's cameras stand where "
                                "its scenes put them")
        camera_placement = None
    else:
        camera_placement = data.get("camera_placement", DEFAULT_PLACEMENT)
        if camera_placement not in CAMERA_PLACEMENTS:
            raise ProtocolError(f"{path}: camera_placement must be one of {', '.join(CAMERA_PLACEMENTS)}, not "
                                f"{camera_placement!r}")
    cameras = _cameras(path, data)
    render_quality = data.get("render_quality")
    if render_quality not in (None, *RENDER_QUALITIES):
        raise ProtocolError(f"{path}: render_quality must be one of {', '.join(RENDER_QUALITIES)}, not "
                            f"{render_quality!r}")
    if benchmark == "metaworld" and render_quality == "default":
        raise ProtocolError(f"{path}: Meta-World renders with the fast settings only (render_quality = \"fast\" "
                            "or no key)")
    unrestored = data.get("unrestored", True)
    if not isinstance(unrestored, bool):
        raise ProtocolError(f"{path}: unrestored must be true or false, not {unrestored!r}")
    detector = crt.get("detector")
    if gated and not detector:
        raise ProtocolError(f"{path}: gated = true needs crt.detector and crt.detector_sha256")
    return Protocol(
        name=need(data, "name", str), purpose=purpose, benchmark=benchmark, tasks=tasks, scene_seeds=seeds,
        episodes_per_task=per_task, max_steps=need(data, "max_steps", int), size=need(data, "size", int),
        cameras=cameras, corruption_seed=int(data.get("corruption_seed", 0)),
        corruptions=list(corruptions), gated=gated,
        policy_path=REPO / need(policy, "path", str, "policy."), policy_sha256=need(policy, "sha256", str, "policy."),
        model=model, model_sha256=model_sha256,
        detector=REPO / detector if detector else None,
        detector_sha256=crt.get("detector_sha256") if detector else None,
        threshold=float(crt.get("threshold", 0.5)), source=data, sha256=hashlib.sha256(raw).hexdigest(),
        scene_draw=scene_draw, camera_placement=camera_placement, render_quality=render_quality,
        unrestored=unrestored,
    )


def cameras_of(source: dict) -> list[str]:
    """The cameras a protocol file names (``camera = "x"`` or ``cameras = [...]``), by default
    Meta-World's corner2 or LIBERO's two: for the loader, and for reports reading a run's copy of
    the file."""
    if "cameras" in source:
        return list(source["cameras"])
    if "camera" in source:
        return [source["camera"]]
    return list(LIBERO_CAMERAS) if source.get("benchmark") == "libero" else ["corner2"]


def _cameras(path: Path, data: dict) -> list[str]:
    """:func:`cameras_of`, after checking that the file names camera or cameras, not both, well formed."""
    if "camera" in data and "cameras" in data:
        raise ProtocolError(f"{path}: name camera or cameras, not both")
    cameras = data.get("cameras", [])
    if "cameras" in data and (not isinstance(cameras, list) or not cameras
                              or not all(isinstance(c, str) for c in cameras) or len(set(cameras)) != len(cameras)):
        raise ProtocolError(f"{path}: cameras must be a non-empty list of camera names without repeats, "
                            f"not {cameras!r}")
    if "camera" in data and not isinstance(data["camera"], str):
        raise ProtocolError(f"{path}: camera must be a camera name, not {data['camera']!r}")
    return cameras_of(data)
