"""``crt-vla-heldout``: how well ACT checkpoints trained by ``lerobot-train`` predict the expert on
episodes they never saw, the validation curve ``lerobot-train`` itself does not draw.

    crt-vla-heldout runs/vla/mt10near-data runs/vla/act-mt10near/checkpoints/*/pretrained_model

``DATA`` is a ``crt-vla-merge`` dataset; its ``merge.json`` names the held-out episodes. Each
checkpoint is scored as it acts: in eval mode, so ACT's VAE encoder is off and the latent is the
prior's zero, through its own preprocessor (the normaliser it was trained with). The score is
ACT's own L1 (normalised action units, padded steps of a chunk counted as zero, averaged like
its training ``l1_loss``) on every chunk (or every ``--every``-th) of the held-out episodes, and, for comparison on the
same terms, on as many training episodes drawn with ``--seed``. One JSON line per checkpoint.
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


def act_l1(loaded, data: Path, repo_id: str, episodes: list[int], batch_size: int, every: int) -> float:
    """ACT's training L1, computed at inference, over every ``every``-th frame of ``episodes``."""
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.utils.constants import ACTION, OBS_IMAGES

    policy = loaded.policy
    meta = LeRobotDatasetMetadata(repo_id, root=data)
    dataset = LeRobotDataset(repo_id, root=data, episodes=episodes,
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    frames = torch.utils.data.Subset(dataset, range(0, len(dataset), every))
    loader = torch.utils.data.DataLoader(frames, batch_size=batch_size, shuffle=False, num_workers=0)
    total, count = 0.0, 0
    with torch.no_grad():
        for batch in loader:
            batch = loaded.preprocessor(batch)
            batch[OBS_IMAGES] = [batch[key] for key in policy.config.image_features]
            predicted, _ = policy.model(batch)
            error = torch.nn.functional.l1_loss(batch[ACTION], predicted, reduction="none")
            error = error * ~batch["action_is_pad"].unsqueeze(-1)
            total += float(error.mean(dim=(1, 2)).sum())
            count += len(predicted)
    return total / count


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
               "held_out_l1": round(act_l1(loaded, args.data, record["repo_id"], record["held_out_episodes"],
                                           args.batch_size, args.every), 5),
               "train_l1": round(act_l1(loaded, args.data, record["repo_id"], training, args.batch_size, args.every),
                                 5),
               "every": args.every,
               "held_out_episodes": len(record["held_out_episodes"]), "train_episodes": len(training)}
        line = json.dumps(row)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
