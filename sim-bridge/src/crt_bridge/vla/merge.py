"""``crt-vla-merge``: one LeRobotDataset from a ``crt-vla-collect`` per-task collection (or several),
for training code that reads one dataset, such as ``lerobot-train --dataset.root``.

    crt-vla-merge runs/vla/mt10near-data runs/vla/mt10near-data-a runs/vla/mt10near-data-b \\
        --held-out-as sim-bridge/checkpoints/metaworld-mt10near/provenance/training.json

The datasets are joined by LeRobot's own ``aggregate_datasets``, in the order ``crt-vla-train``
reads them, so episode ``i`` of the merged dataset is episode ``i`` of a ``crt-vla-train`` run on
the same sources. That is what lets another trainer hold out the very episodes a checkpoint was
validated on: ``--held-out-as`` takes a checkpoint's ``training.json``, checks that it was trained
on datasets of the same sizes, and writes its split into ``OUT/merge.json`` (``train_episodes``,
``held_out_episodes``); ``lerobot-train --dataset.episodes="$(crt-vla-merge --train-episodes OUT)"``
then trains on the rest.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from crt_bridge.vla.dataset import collection_records, dataset_roots, quiet_datasets, single_camera_placement

RECORD = "merge.json"


class SplitMismatch(ValueError):
    """The checkpoint whose split is asked for was trained on other data."""


def metadata(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata("crt/local", root=root)


def source_sizes(roots: list[Path]) -> list[dict]:
    """Per dataset: its root, episode and frame counts, and where its episodes start once merged."""
    sizes, first = [], 0
    for root in roots:
        meta = metadata(root)
        sizes.append({"root": str(root), "episodes": meta.total_episodes, "frames": meta.total_frames,
                      "first_episode": first})
        first += meta.total_episodes
    return sizes


def held_out_of(training_json: Path, sizes: list[dict]) -> list[int]:
    """The held-out episodes of the run ``training_json`` records, refused unless that run read
    datasets of the same episode and frame counts, in the same order."""
    run = json.loads(Path(training_json).read_text())
    data = run["data"]
    theirs = data.get("datasets") or [{"episodes": data["episodes"], "frames": data["frames"]}]
    counts = [(d["episodes"], d["frames"]) for d in theirs]
    ours = [(s["episodes"], s["frames"]) for s in sizes]
    if len(counts) == 1 and len(ours) > 1:
        ours = [(sum(e for e, _ in ours), sum(f for _, f in ours))]
    if counts != ours:
        raise SplitMismatch(f"{training_json} was trained on datasets of (episodes, frames) {counts}; these are "
                            f"{ours}: its held-out episodes would name other episodes here")
    return sorted(int(e) for e in run["settings"]["held_out_episodes"])


def merge(out: Path, sources: list[Path], *, repo_id: str = "crt/merged", held_out_as: Path | None = None) -> dict:
    """Writes the merged dataset at ``out`` and its record, ``out/merge.json``; returns the record."""
    from lerobot.datasets.aggregate import aggregate_datasets

    quiet_datasets()
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; merge into a new folder")
    roots = dataset_roots(sources)
    placement = single_camera_placement(sources, collection_records(sources))
    sizes = source_sizes(roots)
    held_out = held_out_of(held_out_as, sizes) if held_out_as else []
    aggregate_datasets([f"{repo_id}-part{i}" for i in range(len(roots))], repo_id, roots=roots, aggr_root=out)
    total = sum(s["episodes"] for s in sizes)
    merged = metadata(out)
    if (merged.total_episodes, merged.total_frames) != (total, sum(s["frames"] for s in sizes)):
        raise RuntimeError(f"{out}: the merge holds {merged.total_episodes} episodes and {merged.total_frames} "
                           f"frames, the sources {total} and {sum(s['frames'] for s in sizes)}")
    record = {"repo_id": repo_id, "sources": [str(s) for s in sources], "datasets": sizes,
              "camera_placement": placement,
              "episodes": total, "frames": merged.total_frames,
              "split_from": str(held_out_as) if held_out_as else None, "held_out_episodes": held_out,
              "train_episodes": sorted(set(range(total)) - set(held_out))}
    (out / RECORD).write_text(json.dumps(record, indent=1) + "\n")
    return record


def train_episodes(out: Path) -> str:
    """The merged dataset's training episodes as ``lerobot-train --dataset.episodes`` takes them."""
    return json.dumps(json.loads((Path(out) / RECORD).read_text())["train_episodes"], separators=(",", ":"))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-merge", description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path, help="the merged dataset's folder (new)")
    p.add_argument("sources", type=Path, nargs="*", help="per-task collections and datasets, in reading order")
    p.add_argument("--repo-id", default="crt/merged")
    p.add_argument("--held-out-as", type=Path, default=None,
                   help="a checkpoint's training.json: hold out the episodes it was validated on")
    p.add_argument("--train-episodes", action="store_true",
                   help="print OUT's training episodes for lerobot-train --dataset.episodes, and stop")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.train_episodes:
        print(train_episodes(args.out))
        return 0
    if not args.sources:
        parser().error("give the datasets to merge")
    try:
        record = merge(args.out, args.sources, repo_id=args.repo_id, held_out_as=args.held_out_as)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"crt-vla-merge: {err}", file=sys.stderr)
        return 2
    print(f"crt-vla-merge: {args.out}: {record['episodes']} episodes, {record['frames']} frames from "
          f"{len(record['datasets'])} datasets; {len(record['held_out_episodes'])} held out")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
