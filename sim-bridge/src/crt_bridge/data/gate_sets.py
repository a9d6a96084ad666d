"""The corruption detector's data from a split file (``models/gate/*.toml``): ``crt-dataset gate-sets``.

    crt-dataset gate-sets models/gate/metaworld.toml models/data/gate-metaworld

A split file names, for each split (train, dev, test), its tasks, its render styles
(:mod:`crt_bridge.sim.render_styles`), its scene seed and episodes per task, and which corruptions
its frames get. For every (split, style[, group]) this records one clean set and pairs it through
``crt-corrupt --pairs`` with each corruption of that split, then writes ``OUT/sets.json``: one line
per paired set with its split, style, tasks, spec and label, which ``crt-detector`` trains and
evaluates from. Labels: ``restore`` for the paper's five (what the CRT was trained on, the
detector's positives), ``pass`` for corruptions the gate is to leave alone (labelled clean).

The split rule is checked before anything is rendered (:func:`check_split`): no task and no render
style of the test split may appear in training, and dev shares no task with either. Done sets are
kept (a ``DONE`` marker), so a stopped run resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
import shutil
import tomllib
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

from crt_bridge.data.pairs import build_pairs

log = logging.getLogger("crt-dataset")

SETS = "sets.json"
DONE = "DONE"
SPLITS = ("train", "dev", "test")


@dataclass(frozen=True)
class PairedSetPlan:
    split: str
    style: str
    tasks: tuple[str, ...]
    spec: str
    label: str  # "restore" | "pass"
    clean: str  # the clean set's folder, relative to OUT
    path: str  # the paired set's folder, relative to OUT
    seed: int
    # Reported apart from the split's own styles (the closed loop's style in the test split).
    loop_style: bool = False
    # Episodes per task of its clean set.
    episodes: int = 1


class SplitError(ValueError):
    """A split file that would let a held-out task or style into training."""


def load_split(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text())


def split_tasks(part: dict) -> list[str]:
    return [task for group in part["task_groups"] for task in group] if "task_groups" in part else part["tasks"]


def scene_of(task: str, scenes: dict[str, str]) -> str:
    return scenes.get(task, task)


def check_split(split: dict) -> None:
    """Raises :class:`SplitError` when splits share tasks (or, where the file names each task's
    scene in ``[scenes]``, scenes), or test shares a style with training."""
    scenes = split.get("scenes", {})
    tasks = {name: {scene_of(t, scenes) for t in split_tasks(split[name])} for name in SPLITS}
    for a, b in (("train", "dev"), ("train", "test"), ("dev", "test")):
        shared = tasks[a] & tasks[b]
        if shared:
            raise SplitError(f"splits {a} and {b} share tasks: {', '.join(sorted(shared))}")
    for held in ("dev", "test"):
        shared = set(split[held]["styles"]) & set(split["train"]["styles"])
        if shared:
            raise SplitError(f"split {held} shares render styles with train: {', '.join(sorted(shared))}")


def slug(spec: str) -> str:
    return spec.replace(":", "_").replace("@", "-").replace(",", "+")


def plan(split: dict) -> list[PairedSetPlan]:
    """Every paired set the split file asks for, in the order they are made."""
    check_split(split)
    corruptions = split["corruptions"]
    plans = []
    for name in SPLITS:
        part = split[name]
        styles = [(style, False) for style in part["styles"]]
        if part.get("loop_style"):
            styles.append((part["loop_style"], True))
        for style, loop in styles:
            if name == "train":
                # Groups: the tasks split by stride (``groups``), or named (``task_groups``).
                task_groups = part.get("task_groups") or [part["tasks"][g :: part.get("groups", 1)]
                                                          for g in range(part.get("groups", 1))]
                groups = len(task_groups)
                episodes = part.get("group_episodes", [part["episodes"]] * groups)
                for group, group_tasks in enumerate(task_groups):
                    tasks = tuple(group_tasks)
                    # Group g takes entries g, g + groups, ... of each kind's list of severities,
                    # or every entry with ``every_severity``.
                    take = slice(None) if part.get("every_severity") else slice(group, None, groups)
                    specs = [(spec, "restore") for kind in corruptions["train"] for spec in kind[take]]
                    specs += [(spec, "pass") for kind in corruptions["pass_through_train"] for spec in kind[take]]
                    clean = f"{name}/{style}-g{group}/clean"
                    plans += [PairedSetPlan(name, style, tasks, spec, label, clean,
                                            f"{name}/{style}-g{group}/{slug(spec)}", part["seed"],
                                            episodes=episodes[group])
                              for spec, label in specs]
            else:
                specs = [(spec, "restore") for spec in corruptions["paper"]]
                if name == "test":
                    specs += [(spec, "pass") for spec in corruptions["pass_through_test"]]
                clean = f"{name}/{style}/clean"
                plans += [PairedSetPlan(name, style, tuple(part["tasks"]), spec, label, clean,
                                        f"{name}/{style}/{slug(spec)}", part["seed"], loop, part["episodes"])
                          for spec, label in specs]
    paths = [item.path for item in plans]
    repeated = sorted({path for path in paths if paths.count(path) > 1})
    if repeated:
        raise SplitError(f"the split file asks for these paired sets twice: {', '.join(repeated)}")
    return plans


def _record_clean(split: dict, item: PairedSetPlan, out: Path) -> None:
    from crt_bridge.data.recorders import record_libero, record_metaworld

    folder = out / item.clean
    part = split[item.split]
    first_episode = part.get("first_episode") if split["benchmark"] == "libero_10" else None
    if (folder / DONE).exists() and _holds(folder, item, first_episode):
        return
    if folder.exists():
        shutil.rmtree(folder)  # a run stopped mid-set, or a set of other tasks, style or draw: make it again
    log.info("gate-sets: recording %s (%d tasks)", item.clean, len(item.tasks))
    common = {"episodes": item.episodes, "seed": item.seed, "width": split["size"], "height": split["size"],
              "cameras": split["cameras"], "every": split["every"], "render_style": item.style}
    if split["benchmark"] == "metaworld":
        record_metaworld(folder, list(item.tasks), **common, max_steps=split["max_steps"], keep_failed=True)
    elif split["benchmark"] == "libero_10":
        # LIBERO's scenes are its init states (episode id mod 50): each split starts at its own.
        suites = {task.split("/")[0] for task in item.tasks}
        if len(suites) != 1:
            raise ValueError(f"gate-sets: one clean set holds one LIBERO suite's tasks, not {sorted(suites)}")
        indices = [int(task.split("/")[1]) for task in item.tasks]
        record_libero(folder, indices, **common, steps=split["steps"], first_episode=part["first_episode"],
                      suite=suites.pop())
    else:
        raise ValueError(f"gate-sets: benchmark {split['benchmark']!r} is not supported (metaworld, libero_10)")
    (folder / DONE).write_text("")


def corruption_seed(item: PairedSetPlan, base: int) -> int:
    """Each paired set's own seed: clean sets reuse episode ids, so one seed for all would give
    frames of different sets the same draws."""
    return (base * 1_000_003 + zlib.crc32(item.path.encode())) % 2**32


def _holds(clean: Path, item: PairedSetPlan, first_episode: int | None = None) -> bool:
    """Whether the finished clean set ``clean`` is of the plan's tasks, render style, seed and
    episode count (and, where given, starts at ``first_episode``: LIBERO's init states)."""
    meta = json.loads((clean / "meta.json").read_text())
    episodes = [json.loads(line) for line in (clean / "episodes.jsonl").read_text().splitlines() if line.strip()]
    starts_right = first_episode is None or min(e["episode"] for e in episodes) == first_episode
    return (meta["tasks"] == list(item.tasks) and meta.get("render_style") == item.style
            and meta.get("seed") == item.seed and len(episodes) == item.episodes * len(item.tasks)
            and starts_right)


def _pair(item: PairedSetPlan, out: Path, base_seed: int) -> None:
    folder = out / item.path
    # Made from the clean set as it is now (a remade clean set is newer than its old pairs).
    if (folder / DONE).exists() and (folder / DONE).stat().st_mtime >= (out / item.clean / DONE).stat().st_mtime:
        return
    if folder.exists():
        shutil.rmtree(folder)
    build_pairs(out / item.clean, folder, spec=item.spec, seed=corruption_seed(item, base_seed))
    (folder / DONE).write_text("")


def build_gate_sets(split_path: Path, out: Path, *, corruption_seed: int = 0) -> list[PairedSetPlan]:
    split = load_split(split_path)
    plans = plan(split)
    out.mkdir(parents=True, exist_ok=True)
    for item in plans:
        _record_clean(split, item, out)
        _pair(item, out, corruption_seed)
    with open(out / SETS, "w") as handle:
        for item in plans:
            handle.write(json.dumps(asdict(item), sort_keys=True) + "\n")
    (out / "split.toml").write_text(Path(split_path).read_text())
    return plans


def read_sets(path: Path) -> list[PairedSetPlan]:
    """The paired sets a ``sets.json`` lists (paths relative to its folder)."""
    rows = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    return [PairedSetPlan(**(row | {"tasks": tuple(row["tasks"])})) for row in rows]
