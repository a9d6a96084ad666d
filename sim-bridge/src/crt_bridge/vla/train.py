"""``crt-vla-train``: behaviour cloning of the ``crt_pixel`` policy on ``crt-vla-collect`` data.

    crt-vla-collect runs/vla/data --task button-press-topdown-v3 --task handle-press-v3 \
        --task coffee-button-v3 --episodes 48
    crt-vla-train runs/vla/data --out runs/vla/policy --epochs 14

One loop a reader holds in their head: load the arrays, compute the state statistics (the
normaliser's, saved with the processors), AdamW with a cosine schedule, MSE on the expert's action,
a LeRobot-format checkpoint (``config.json``, ``model.safetensors``, ``policy_*processor*.json`` +
statistics) after every epoch, one JSON line of metrics per epoch. Seeded. No pickle anywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def load_arrays(folders: list[Path]) -> tuple[dict[str, np.ndarray], dict]:
    metas = [json.loads((folder / "collect.json").read_text()) for folder in folders]
    if len({(m["size"], m["camera"]) for m in metas}) != 1:
        raise ValueError("the data folders differ in image size or camera")
    parts = [np.load(path, allow_pickle=False) for folder in folders for path in sorted(folder.glob("*.npz"))]
    if not parts:
        raise FileNotFoundError(f"no .npz in {folders}; run crt-vla-collect first")
    arrays = {key: np.concatenate([p[key] for p in parts]) for key in ("image", "state", "action")}
    meta = {**metas[0], "seeds": [m["seed"] for m in metas], "tasks": [t for m in metas for t in m["tasks"]]}
    return arrays, meta


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-vla-train", description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path, nargs="+", help="crt-vla-collect folders")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--epochs", type=int, default=14)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--init", type=Path, help="start from this checkpoint's weights (fine-tuning)")
    parser.add_argument("--time-budget-min", type=float, default=None, help="stop after the epoch that passes it")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    import torch

    from crt_bridge.vla.pixel_policy import CrtPixelPolicy, default_config, make_crt_pixel_pre_post_processors

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    try:
        arrays, meta = load_arrays(args.data)
    except (ValueError, FileNotFoundError) as err:
        print(f"crt-vla-train: {err}", file=sys.stderr)
        return 2
    size, camera = int(meta["size"]), meta["camera"]
    images = torch.from_numpy(arrays["image"]).permute(0, 3, 1, 2).contiguous()  # uint8 [N,3,H,W]
    states = torch.from_numpy(arrays["state"])
    actions = torch.from_numpy(arrays["action"])
    n = len(actions)
    stats = {
        "observation.state": {"mean": states.mean(0), "std": states.std(0).clamp_min(1e-3),
                              "min": states.min(0).values, "max": states.max(0).values},
        "action": {"mean": actions.mean(0), "std": actions.std(0), "min": actions.min(0).values,
                   "max": actions.max(0).values},
    }
    config = default_config(camera, size, lr=args.lr)
    policy = CrtPixelPolicy(config)
    if args.init:
        from safetensors.torch import load_file

        policy.load_state_dict(load_file(str(args.init / "model.safetensors")))
    policy.to(memory_format=torch.channels_last)
    preprocessor, postprocessor = make_crt_pixel_pre_post_processors(config, stats)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=args.lr, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(n / args.batch_size)
    total = steps_per_epoch * args.epochs
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: min(1.0, (step + 1) / 100) * 0.5 * (1 + math.cos(math.pi * min(step / total, 1.0)))
    )
    state_mean, state_std = stats["observation.state"]["mean"], stats["observation.state"]["std"]
    image_key = f"observation.images.{camera}"
    args.out.mkdir(parents=True, exist_ok=True)
    log = (args.out / "train.jsonl").open("a")
    tasks = ", ".join(sorted({t["task"] for t in meta["tasks"]}))
    print(f"crt-vla-train: {n} samples ({tasks}), {sum(p.numel() for p in policy.parameters())} params, "
          f"init {args.init or 'random'}, {steps_per_epoch} steps/epoch", flush=True)
    generator = torch.Generator().manual_seed(args.seed)
    start = time.monotonic()
    for epoch in range(1, args.epochs + 1):
        policy.train()
        order = torch.randperm(n, generator=generator)
        losses, l1s = [], []
        for i in range(steps_per_epoch):
            idx = order[i * args.batch_size : (i + 1) * args.batch_size]
            batch = {
                image_key: (images[idx].float() / 255.0).contiguous(memory_format=torch.channels_last),
                "observation.state": (states[idx] - state_mean) / state_std,
                "action": actions[idx],
            }
            loss, info = policy.forward(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            schedule.step()
            losses.append(loss.item())
            l1s.append(info["l1"])
        row = {"epoch": epoch, "loss": float(np.mean(losses)), "l1": float(np.mean(l1s)),
               "lr": schedule.get_last_lr()[0], "elapsed_s": round(time.monotonic() - start, 1)}
        print(json.dumps(row), flush=True)
        log.write(json.dumps(row) + "\n")
        log.flush()
        policy.save_pretrained(args.out)
        preprocessor.save_pretrained(args.out)
        postprocessor.save_pretrained(args.out)
        if args.time_budget_min and time.monotonic() - start > 60 * args.time_budget_min:
            print(f"crt-vla-train: time budget reached after epoch {epoch}", flush=True)
            break
    summary = {"data": meta, "args": {k: str(v) for k, v in vars(args).items()}, "samples": n}
    (args.out / "training.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
