"""``crt-vla-heldout``: how well ACT checkpoints trained by ``lerobot-train`` predict the expert on
episodes they never saw, the validation curve ``lerobot-train`` itself does not draw.

    crt-vla-heldout runs/vla/mt10near-data runs/vla/act-mt10near/checkpoints/*/pretrained_model

``DATA`` is a ``crt-vla-merge`` dataset; its ``merge.json`` names the held-out episodes. Each
checkpoint is scored as it acts: in eval mode, so ACT's VAE encoder is off and the latent is the
prior's zero, through its own preprocessor (the normaliser it was trained with). The score is
ACT's own L1 (normalised action units, padded steps of a chunk counted as zero, averaged like
its training ``l1_loss``) on every chunk (or every ``--every``-th) of the held-out episodes, and,
for comparison on the same terms, on as many training episodes drawn with ``--seed``. One JSON
line per checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from crt_bridge.vla.merge import RECORD


def draw_training_episodes(record: dict, seed: int) -> list[int]:
    """As many training episodes as there are held-out ones, drawn with ``seed``."""
    rng = np.random.default_rng([seed, 23])
    k = min(len(record["held_out_episodes"]), len(record["train_episodes"]))
    return sorted(int(e) for e in rng.choice(record["train_episodes"], size=k, replace=False))


class ChunkedFrames:
    """The merged dataset's frames as ACT trains on them: each frame's observation with the next
    ``chunk`` actions of its episode, the steps past its end flagged in ``action_is_pad``. (LeRobot's
    own ``delta_timestamps`` query builds the same batch, but decodes every image of the rows whose
    actions it reads: twenty images for one frame's chunk. Here the actions are read once.)"""

    def __init__(self, data: Path, repo_id: str):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.utils.constants import ACTION

        self.dataset = LeRobotDataset(repo_id, root=data)
        self.actions = np.stack(self.dataset.hf_dataset.select_columns([ACTION]).with_format("numpy")[ACTION])
        episodes = self.dataset.meta.episodes
        self.bounds = {int(e): (int(a), int(b)) for e, a, b in
                       zip(episodes["episode_index"], episodes["dataset_from_index"], episodes["dataset_to_index"],
                           strict=True)}

    def indices(self, episodes: list[int], every: int) -> list[int]:
        """Every ``every``-th frame of each of ``episodes``, in order."""
        return [i for e in episodes for i in range(*self.bounds[e])][::every]

    def batch(self, indices: list[int], chunk: int) -> dict:
        import torch
        from lerobot.utils.constants import ACTION

        rows = [self.dataset[i] for i in indices]
        out = {key: torch.stack([row[key] for row in rows]) for key in rows[0] if torch.is_tensor(rows[0][key])}
        out["task"] = [row["task"] for row in rows]
        chunks, pads = [], []
        for index, row in zip(indices, rows, strict=True):
            _, end = self.bounds[int(row["episode_index"])]
            steps = np.arange(index, index + chunk)
            pads.append(steps >= end)
            chunks.append(self.actions[np.minimum(steps, end - 1)])
        out[ACTION] = torch.from_numpy(np.stack(chunks)).float()
        out["action_is_pad"] = torch.from_numpy(np.stack(pads))
        return out


def act_l1(loaded, frames: ChunkedFrames, indices: list[int], batch_size: int) -> float:
    """ACT's training L1, computed at inference, over the frames ``indices``."""
    import torch
    from lerobot.utils.constants import ACTION, OBS_IMAGES

    policy = loaded.policy
    total = 0.0
    with torch.no_grad():
        for start in range(0, len(indices), batch_size):
            batch = loaded.preprocessor(frames.batch(indices[start : start + batch_size], policy.config.chunk_size))
            batch[OBS_IMAGES] = [batch[key] for key in policy.config.image_features]
            predicted, _ = policy.model(batch)
            error = torch.nn.functional.l1_loss(batch[ACTION], predicted, reduction="none")
            error = error * ~batch["action_is_pad"].unsqueeze(-1)
            total += float(error.mean(dim=(1, 2)).sum())
    return total / len(indices)


def checkpoint_step(path: Path) -> int | None:
    """lerobot-train's ``checkpoints/NNNNNN/pretrained_model``: NNNNNN."""
    name = Path(path).resolve().parent.name
    return int(name) if name.isdigit() else None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-heldout", description=__doc__.split("\n\n")[0])
    p.add_argument("data", type=Path, help="a crt-vla-merge dataset (with merge.json)")
    p.add_argument("checkpoints", type=Path, nargs="+", help="ACT pretrained_model folders")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--every", type=int, default=1,
                   help="score every N-th frame (neighbouring frames' chunks overlap; 1: all)")
    p.add_argument("--seed", type=int, default=0, help="draws the training episodes scored beside the held-out")
    p.add_argument("--out", type=Path, default=None, help="also append the JSON lines to this file")
    return p


def main(argv: list[str] | None = None) -> int:
    from crt_bridge.vla.policy import PolicyLoadError, load_policy

    args = parser().parse_args(argv)
    record_path = args.data / RECORD
    if not record_path.is_file():
        print(f"crt-vla-heldout: {record_path} missing: {args.data} is not a crt-vla-merge dataset", file=sys.stderr)
        return 2
    record = json.loads(record_path.read_text())
    if not record["held_out_episodes"]:
        print(f"crt-vla-heldout: {args.data} holds nothing out (merged without --held-out-as)", file=sys.stderr)
        return 2
    training = draw_training_episodes(record, args.seed)
    frames = ChunkedFrames(args.data, record["repo_id"])
    held_out_frames = frames.indices(record["held_out_episodes"], args.every)
    training_frames = frames.indices(training, args.every)
    for checkpoint in args.checkpoints:
        try:
            loaded = load_policy(str(checkpoint))
        except PolicyLoadError as err:
            print(f"crt-vla-heldout: {checkpoint}: {err}", file=sys.stderr)
            return 2
        if loaded.type != "act":
            print(f"crt-vla-heldout: {checkpoint} is a {loaded.type!r} policy; this scores ACT", file=sys.stderr)
            return 2
        row = {"checkpoint": str(checkpoint), "step": checkpoint_step(checkpoint),
               "held_out_l1": round(act_l1(loaded, frames, held_out_frames, args.batch_size), 5),
               "train_l1": round(act_l1(loaded, frames, training_frames, args.batch_size), 5),
               "held_out_episodes": len(record["held_out_episodes"]), "train_episodes": len(training),
               "frames_scored": [len(held_out_frames), len(training_frames)], "every": args.every}
        line = json.dumps(row)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
