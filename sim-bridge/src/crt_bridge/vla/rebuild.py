"""Rebuild a checkpoint's demonstrations from its provenance, and check that they are the ones it
was trained on.

    python -m crt_bridge.vla.rebuild sim-bridge/checkpoints/libero10-3task-chunk10-s2 \\
        --out runs/vla/rebuilt [--jobs 2]

Why: the datasets a policy was trained on (hundreds of MB of frames) stay on the machine that
collected them, and each session may start on a fresh one. What a checkpoint keeps is the record
of every collection (``provenance/collect-*.json``, one per task): the ``crt-vla-collect``
command, and per episode the scene, the DART noise, the steps taken and the outcome. The scripted
experts act on the simulator's privileged state and replay on one machine. On another machine
most episodes replay too, but not all: the simulator and controller round by the machine
(``results/libero3-chunk10-s2-numerics/``: of the third LIBERO policy's 240 recorded episodes, 28
took other steps on another machine, and 8 of them had another outcome). The frames are rendered afresh.

Each recorded collection runs again as one process per task (its command, with that task alone;
a task's scenes and noise depend on the seed and the episode, not on the tasks collected beside
it) into ``OUT/<collection>-<task>/``, its output into ``OUT/<collection>-<task>.log``,
``--jobs`` at a time. Then every episode is compared with the record. Each difference is
reported and the exit status is 1: the datasets (still listed) are then this machine's replay of
the recipe, not the checkpoint's own data. A collector that fails is exit status 2. ``crt-vla-collect --per-task`` skips
finished tasks, so the same command resumes.
The last lines printed are the dataset folders, in the checkpoint's training order, for
``crt-vla-train``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from crt_bridge.vla.dataset import collection_records, task_root

# What makes an episode the same episode: where it started, how it was perturbed, how it went.
EPISODE_FIELDS = ("task", "scene", "sigma", "steps", "success")


@dataclass(frozen=True)
class Collection:
    """One task's recorded collection and where it is rebuilt."""

    record: Path
    task: str
    argv: list[str]  # crt-vla-collect's arguments, the output folder first
    episodes: list[dict]  # the record's episode log
    recorded_out: Path  # where the recorded collection wrote (how training.json names its data)

    @property
    def out(self) -> Path:
        return Path(self.argv[0])

    @property
    def dataset(self) -> Path:
        return task_root(self.out, self.task)

    @property
    def log(self) -> Path:  # beside the collection: the collector refuses a folder that holds anything else
        return self.out.with_name(self.out.name + ".log")


def one_task_argv(argv: list[str], task: str, out: Path) -> list[str]:
    """The recorded command with ``out`` as its output folder and ``task`` as its only task."""
    if "--per-task" not in argv:
        raise ValueError(f"{argv}: not a --per-task collection; only those are rebuilt task by task")
    rest, options = [], iter(argv[1:])
    for token in options:
        if token == "--task":
            next(options)  # the recorded tasks: replaced by this one
        else:
            rest.append(token)
    return [str(out), *rest, "--task", task]


def plan(checkpoint: Path, out: Path) -> list[Collection]:
    """Every recorded collection of ``checkpoint``, in its records' name order, to rebuild under ``out``."""
    records = sorted((checkpoint / "provenance").glob("collect-*.json"))
    if not records:
        raise FileNotFoundError(f"{checkpoint}/provenance has no collect-*.json: nothing records its data")
    collections = []
    for path in records:
        record = json.loads(path.read_text())
        (entry,) = record["tasks"]  # a per-task record names its own task only
        task = entry["task"]
        folder = out / f"{Path(record['argv'][0]).name}-{task.replace('/', '__')}"
        collections.append(Collection(path, task, one_task_argv(record["argv"], task, folder),
                                      record["episode_log"], Path(record["argv"][0])))
    return collections


def differences(recorded: list[dict], rebuilt: list[dict]) -> list[str]:
    """Where the rebuilt episode log is not the recorded one, episode by episode."""
    problems = []
    if len(recorded) != len(rebuilt):
        problems.append(f"{len(rebuilt)} episodes where the record has {len(recorded)}")
    for number, (old, new) in enumerate(zip(recorded, rebuilt, strict=False)):
        changed = [f"{field} {old.get(field)!r} -> {new.get(field)!r}" for field in EPISODE_FIELDS
                   if old.get(field) != new.get(field)]
        if changed:
            problems.append(f"episode {number}: {', '.join(changed)}")
    return problems


def episodes_differing(recorded: list[dict], rebuilt: list[dict]) -> int:
    """How many episodes went otherwise: those that differ, and those one log has and the other lacks."""
    paired = sum(any(old.get(f) != new.get(f) for f in EPISODE_FIELDS)
                 for old, new in zip(recorded, rebuilt, strict=False))
    return paired + abs(len(recorded) - len(rebuilt))


def training_order(checkpoint: Path, collections: list[Collection]) -> list[Path]:
    """The rebuilt datasets in the order the checkpoint's training read its datasets (its
    ``training.json`` names them by the machine's absolute paths: matched on collection, ``tasks``
    and task folder)."""
    training = json.loads((checkpoint / "provenance" / "training.json").read_text())
    sources = training.get("settings", {}).get("data", [])
    by_source = {task_root(c.recorded_out, c.task).parts[-3:]: c.dataset for c in collections}
    ordered = [by_source[Path(s).parts[-3:]] for s in sources if Path(s).parts[-3:] in by_source]
    if len(ordered) != len(collections):
        raise ValueError(f"{checkpoint}: training.json's data ({sources}) is not its recorded collections")
    return ordered


def collect(collection: Collection, collector: str) -> int:
    collection.out.parent.mkdir(parents=True, exist_ok=True)
    with collection.log.open("a") as log:
        return subprocess.run([collector, *collection.argv], stdout=log, stderr=subprocess.STDOUT).returncode


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m crt_bridge.vla.rebuild", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--out", type=Path, default=Path("runs/vla/rebuilt"))
    p.add_argument("--jobs", type=int, default=2, help="collections run side by side (one core each)")
    p.add_argument("--collector", default=str(Path(sys.executable).with_name("crt-vla-collect")))
    args = p.parse_args(argv)
    collections = plan(args.checkpoint, args.out)
    for collection in collections:
        print(f"rebuild: {collection.task} from {collection.record.name} -> {collection.out}", flush=True)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        codes = list(pool.map(lambda c: collect(c, args.collector), collections))
    broken, differing, episodes = False, 0, 0
    for collection, code in zip(collections, codes, strict=True):
        if code != 0:
            print(f"rebuild: {collection.task} ({collection.record.name}): crt-vla-collect exited {code}, "
                  f"see {collection.log}", file=sys.stderr)
            broken = True
            continue
        (written,) = collection_records([collection.dataset])
        if written is None:
            print(f"rebuild: {collection.task} ({collection.record.name}): the collector wrote no record in "
                  f"{collection.dataset}, see {collection.log}", file=sys.stderr)
            broken = True
            continue
        rebuilt = written["episode_log"]
        problems = differences(collection.episodes, rebuilt)
        for problem in problems:
            print(f"rebuild: {collection.task} ({collection.record.name}): {problem}", file=sys.stderr)
        differing += episodes_differing(collection.episodes, rebuilt)
        episodes += len(collection.episodes)
        print(f"rebuild: {collection.task} ({collection.record.name}): "
              f"{'differs from' if problems else 'the same as'} the record, {len(rebuilt)} episodes")
    if broken:
        return 2
    if differing:
        # Still listed: the same recipe replayed here is training data, only not the checkpoint's own.
        print(f"rebuild: {differing} of {episodes} episodes went otherwise than recorded: these datasets are "
              "this machine's replay of the checkpoint's recipe, not the data it was trained on", file=sys.stderr)
    for dataset in training_order(args.checkpoint, collections):
        print(dataset)
    return 1 if differing else 0


if __name__ == "__main__":
    raise SystemExit(main())
