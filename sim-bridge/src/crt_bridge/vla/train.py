"""``crt-vla-train``: behaviour cloning of the pixel policies on ``crt-vla-collect`` data.

    # crt_pixel, one task family, from npz folders (the shipped checkpoint's way):
    crt-vla-collect runs/vla/data --task button-press-topdown-v3 --task handle-press-v3 \
        --task coffee-button-v3 --episodes 48
    crt-vla-train runs/vla/data --out runs/vla/policy --epochs 14
    # crt_pixel_mt, conditioned on the instruction, from a LeRobotDataset:
    crt-vla-collect runs/vla/mt-data --format lerobot --task reach-v3 --task push-v3 --episodes 60 --size 120 --seed 0
    crt-vla-train runs/vla/mt-data --out runs/vla/mt-policy --epochs 20 --time-budget-min 60
    crt-vla-train runs/vla/mt-data --out runs/vla/mt-policy --epochs 20 --resume   # carries on

    # the augmentation twin: the same policy, half its samples shown corrupted (the paper's five):
    crt-vla-train runs/vla/mt-data --out runs/vla/mt-twin --epochs 20 --corrupt-share 0.5 --corruption-seed 0

The data picks the policy: npz folders train ``crt_pixel``, a LeRobotDataset (read through
``LeRobotDataset``, :mod:`crt_bridge.vla.dataset`), or a ``crt-vla-collect --per-task`` folder of
them, trains ``crt_pixel_mt`` on its instructions, seeing the cameras named (``--camera``, repeatable,
default the dataset's first; LIBERO's policy sees agentview and wrist), with the data's state and
action widths (Meta-World 4 and 4, LIBERO 8 and 7).

One loop a reader holds in their head: load the arrays, hold out whole episodes per task for
validation (``--val-fraction``), compute the state statistics on the training episodes (the
normaliser's, saved with the processors), AdamW with a cosine schedule, MSE on the expert's
action. After every epoch: a LeRobot-format checkpoint in ``--out`` (``config.json``,
``model.safetensors``, ``policy_*processor*.json`` + statistics), LeRobot's ``training_state/``
beside it (optimizer, scheduler, RNG and step, as safetensors + JSON), and one JSON line of metrics
(training and validation loss, per task too) on stdout and in ``train.jsonl``. ``--resume``
continues from that state: the same data and settings, checked, give the same run as one without
a stop. Seeded. No pickle anywhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# What a resumed run must share with the run it resumes (besides the data).
RUN_SETTINGS = ("epochs", "batch_size", "lr", "seed", "val_fraction", "channels", "init")


@dataclass
class Samples:
    """Training data in memory: per camera uint8 images [N, 3, H, W], states, actions, a run-wide
    episode id per sample, and (multi-task data) the sample's instruction as an index into
    ``instructions``."""

    images: dict[str, np.ndarray]
    states: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    task_ids: np.ndarray | None
    instructions: list[str] | None
    cameras: tuple[str, ...]
    size: int
    meta: dict


def load_npz(folders: list[Path]) -> Samples:
    metas = [json.loads((folder / "collect.json").read_text()) for folder in folders]
    if len({(m["size"], m["camera"]) for m in metas}) != 1:
        raise ValueError("the data folders differ in image size or camera")
    parts = [np.load(path, allow_pickle=False) for folder in folders for path in sorted(folder.glob("*.npz"))]
    if not parts:
        raise FileNotFoundError(f"no .npz in {folders}; run crt-vla-collect first")
    # Each file numbers its episodes from 0: make them unique across files.
    offsets = np.cumsum([0] + [int(p["episode"].max()) + 1 for p in parts[:-1]])
    episodes = np.concatenate([p["episode"].astype(np.int64) + off for p, off in zip(parts, offsets, strict=True)])
    meta = {**metas[0], "seeds": [m["seed"] for m in metas], "tasks": [t for m in metas for t in m["tasks"]]}
    images = np.concatenate([p["image"] for p in parts]).transpose(0, 3, 1, 2)
    return Samples({meta["camera"]: np.ascontiguousarray(images)}, np.concatenate([p["state"] for p in parts]),
                   np.concatenate([p["action"] for p in parts]), episodes, None, None, (meta["camera"],),
                   int(meta["size"]), meta)


def load_data(paths: list[Path], cameras: list[str] | None = None) -> Samples:
    """npz folders, or LeRobotDatasets and ``crt-vla-collect --per-task`` folders of them (read as
    one data set), whose ``cameras`` (default: the first's first) the policy sees."""
    from crt_bridge.vla.dataset import is_lerobot_dataset, is_per_task_collection, load_training_arrays

    lerobot = [is_lerobot_dataset(path) or is_per_task_collection(path) for path in paths]
    if not any(lerobot):
        if cameras:
            raise ValueError("--camera picks a LeRobotDataset's cameras; an npz folder holds one")
        return load_npz(paths)
    if not all(lerobot):
        raise ValueError("give LeRobotDatasets and per-task folders, or only crt-vla-collect npz folders, not both")
    a = load_training_arrays(list(paths), cameras)
    return Samples(a.images, a.states, a.actions, a.episodes, a.task_ids, a.instructions, a.cameras, a.size, a.meta)


def split_episodes(samples: Samples, fraction: float, seed: int) -> list[int]:
    """The held-out episodes: ``round(fraction * n)`` of each task's ``n`` (at least one when
    ``fraction > 0`` and the task has two), drawn with ``seed``."""
    if fraction <= 0:
        return []
    rng = np.random.default_rng([seed, 11])
    tasks = samples.task_ids if samples.task_ids is not None else np.zeros(len(samples.episodes), dtype=np.int64)
    held_out = []
    for task in np.unique(tasks):
        episodes = np.unique(samples.episodes[tasks == task])
        k = min(len(episodes) - 1, max(1, round(fraction * len(episodes))))
        if k > 0:
            held_out += sorted(int(e) for e in rng.choice(episodes, size=k, replace=False))
    return held_out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crt-vla-train", description=__doc__.split("\n\n")[0])
    p.add_argument("data", type=Path, nargs="+",
                   help="crt-vla-collect npz folders, or LeRobotDataset roots and --per-task folders (one data set)")
    p.add_argument("--camera", action="append", help="a LeRobotDataset's camera the policy sees, repeatable "
                   "(default: its first: corner2, agentview; LIBERO: --camera agentview --camera wrist)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=14, help="of the cosine schedule (a resumed run keeps it)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--val-fraction", type=float, default=None,
                   help="share of each task's episodes held out for validation (default: 0.1 for a "
                   "LeRobotDataset, 0 for npz folders, as the shipped crt_pixel was trained)")
    p.add_argument("--channels", type=int, nargs="+", help="crt_pixel_mt's conv widths (default: the config's)")
    p.add_argument("--init", type=Path, help="start from this checkpoint's weights (fine-tuning)")
    p.add_argument("--resume", action="store_true", help="carry on from --out's last epoch (training_state/)")
    p.add_argument("--snapshot-every", type=int, default=0,
                   help="also keep every Nth epoch's checkpoint in OUT/epochs/NNN (for the dev protocol to choose)")
    p.add_argument("--corrupt-share", type=float, default=0.0,
                   help="the augmentation twin: the share of training samples shown corrupted, each with its "
                   "episode's one of the paper's five (crt-corrupt, made once into OUT/augment/); 0: clean only")
    p.add_argument("--corruption-seed", type=int, default=0, help="seed of the corruptions' draws (--corrupt-share)")
    p.add_argument("--chunk-size", type=int, default=1,
                   help="crt_pixel_mt: actions predicted from one frame (the expert's next K are the target)")
    p.add_argument("--n-action-steps", type=int, default=None,
                   help="crt_pixel_mt: actions of a chunk played before the next prediction (default: the chunk)")
    p.add_argument("--time-budget-min", type=float, default=None,
                   help="stop after the epoch that passes it (resume later with --resume)")
    return p


def run_settings(args, samples: Samples, held_out: list[int]) -> dict:
    settings = {**{name: str(getattr(args, name)) for name in RUN_SETTINGS},
                "data": [str(path.resolve()) for path in args.data], "samples": len(samples.actions),
                "held_out_episodes": held_out}
    if args.camera:
        # Only when named, so a run started before --camera existed still resumes; one camera by its
        # name, as runs from before several cameras were possible recorded it.
        settings["camera"] = args.camera[0] if len(args.camera) == 1 else args.camera
    if args.corrupt_share:
        # Likewise only for a twin.
        settings["corrupt_share"] = str(args.corrupt_share)
        settings["corruption_seed"] = str(args.corruption_seed)
    if args.chunk_size != 1:
        # And for a chunked policy.
        settings["chunk_size"] = str(args.chunk_size)
        settings["n_action_steps"] = str(args.n_action_steps)
    return settings


def chunk_rows(episodes: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """For each sample, the rows of its next ``chunk`` actions (``[N, chunk]``; past the episode's
    end its last row again) and which of them are padding. The samples of an episode must be
    consecutive rows, in step order, as a LeRobotDataset stores them."""
    starts = np.flatnonzero(np.r_[True, episodes[1:] != episodes[:-1]])
    if len(np.unique(episodes)) != len(starts):
        raise ValueError("an episode's samples are not consecutive rows; action chunks need them in step order")
    ends = np.r_[starts[1:], len(episodes)] - 1  # each run's last row
    last = np.repeat(ends, np.diff(np.r_[starts, len(episodes)]))  # [N]: the sample's episode's last row
    rows = np.arange(len(episodes))[:, None] + np.arange(chunk)[None, :]
    return np.minimum(rows, last[:, None]), rows > last[:, None]


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    import torch
    from lerobot.utils.train_utils import load_training_state, save_training_state

    from crt_bridge.vla import pixel_mt_policy, pixel_policy

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    if args.n_action_steps is None:
        args.n_action_steps = args.chunk_size
    try:  # before the data are decoded: the config would refuse it only after
        pixel_mt_policy.check_chunking(args.chunk_size, args.n_action_steps)
    except ValueError as err:
        print(f"crt-vla-train: {err} (--chunk-size, --n-action-steps)", file=sys.stderr)
        return 2
    try:
        samples = load_data(args.data, args.camera)
    except (ValueError, FileNotFoundError) as err:
        print(f"crt-vla-train: {err}", file=sys.stderr)
        return 2
    multitask = samples.instructions is not None
    if args.chunk_size != 1 and not multitask:
        print("crt-vla-train: --chunk-size is crt_pixel_mt's (LeRobotDataset data)", file=sys.stderr)
        return 2
    if args.val_fraction is None:
        args.val_fraction = 0.1 if multitask else 0.0
    held_out = split_episodes(samples, args.val_fraction, args.seed)
    is_val = np.isin(samples.episodes, held_out)
    train_idx = torch.from_numpy(np.flatnonzero(~is_val))
    val_idx = torch.from_numpy(np.flatnonzero(is_val))
    settings = run_settings(args, samples, held_out)
    summary_path = args.out / "training.json"
    if args.resume:
        if not (args.out / "training_state").is_dir() or not summary_path.is_file():
            print(f"crt-vla-train: nothing to resume in {args.out} (no training_state/ or training.json)",
                  file=sys.stderr)
            return 2
        before = json.loads(summary_path.read_text())["settings"]
        differ = sorted(k for k in set(before) | set(settings) if before.get(k) != settings.get(k))
        if differ:
            print(f"crt-vla-train: --resume with other data or settings than {args.out} was trained with: "
                  + ", ".join(f"{k} {before.get(k)!r} -> {settings.get(k)!r}" for k in differ), file=sys.stderr)
            return 2

    images = {camera: torch.from_numpy(array) for camera, array in samples.images.items()}  # uint8 [N,3,H,W]
    states = torch.from_numpy(samples.states)
    actions = torch.from_numpy(samples.actions)
    train_states, train_actions = states[train_idx], actions[train_idx]
    stats = {
        "observation.state": {"mean": train_states.mean(0), "std": train_states.std(0).clamp_min(1e-3),
                              "min": train_states.min(0).values, "max": train_states.max(0).values},
        "action": {"mean": train_actions.mean(0), "std": train_actions.std(0), "min": train_actions.min(0).values,
                   "max": train_actions.max(0).values},
    }
    if multitask:
        extra = {"channels": tuple(args.channels)} if args.channels else {}
        extra.update(chunk_size=args.chunk_size, n_action_steps=args.n_action_steps)
        config = pixel_mt_policy.default_config(list(samples.cameras), samples.size, samples.instructions, lr=args.lr,
                                                state_dim=samples.states.shape[1],
                                                action_dim=samples.actions.shape[1], **extra)
        policy = pixel_mt_policy.CrtPixelMtPolicy(config)
        preprocessor, postprocessor = pixel_mt_policy.make_crt_pixel_mt_pre_post_processors(config, stats)
    else:
        if args.channels:
            print("crt-vla-train: --channels is crt_pixel_mt's (LeRobotDataset data)", file=sys.stderr)
            return 2
        config = pixel_policy.default_config(samples.cameras[0], samples.size, lr=args.lr)
        policy = pixel_policy.CrtPixelPolicy(config)
        preprocessor, postprocessor = pixel_policy.make_crt_pixel_pre_post_processors(config, stats)
    if args.init or args.resume:
        from safetensors.torch import load_file

        policy.load_state_dict(load_file(str((args.out if args.resume else args.init) / "model.safetensors")))
    policy.to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=args.lr, weight_decay=config.weight_decay)
    n = len(train_idx)
    steps_per_epoch = math.ceil(n / args.batch_size)
    total = steps_per_epoch * args.epochs
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: min(1.0, (step + 1) / 100) * 0.5 * (1 + math.cos(math.pi * min(step / total, 1.0)))
    )
    generator = torch.Generator().manual_seed(args.seed)
    first_epoch = 1
    if args.resume:
        step, optimizer, schedule = load_training_state(args.out, optimizer, schedule)  # + the RNG states
        first_epoch = step // steps_per_epoch + 1
        for _ in range(first_epoch - 1):  # the epoch orders drawn so far
            torch.randperm(n, generator=generator)
    state_mean, state_std = stats["observation.state"]["mean"], stats["observation.state"]["std"]
    task_ids = torch.from_numpy(samples.task_ids) if multitask else None
    if args.chunk_size > 1:
        rows, pads = (torch.from_numpy(a) for a in chunk_rows(samples.episodes, args.chunk_size))

    corrupted = None
    if args.corrupt_share:
        from crt_bridge.vla import augment

        if not 0.0 < args.corrupt_share <= 1.0:
            print(f"crt-vla-train: --corrupt-share {args.corrupt_share} is outside (0, 1]", file=sys.stderr)
            return 2
        task_of_frame = samples.task_ids if multitask else np.zeros(len(samples.episodes), np.int64)
        corrupted = {}
        for camera in samples.cameras:
            # One camera's copy where runs from before several cameras kept it, OUT/augment/.
            folder = args.out / "augment" / (camera if len(samples.cameras) > 1 else "")
            try:
                corrupted[camera] = augment.corrupted_copy(
                    augment.Frames(samples.images[camera], samples.episodes, task_of_frame, camera), folder,
                    seed=args.corruption_seed)
            except augment.StaleCopy as err:
                print(f"crt-vla-train: {err}", file=sys.stderr)
                return 2

    def batch_of(idx, pixels=None):
        """``pixels``: per camera the batch's uint8 images, when not the clean ones (the twin's)."""
        batch = {
            "observation.state": (states[idx] - state_mean) / state_std,
            "action": actions[idx],
        }
        if args.chunk_size > 1:
            batch["action"], batch["action_is_pad"] = actions[rows[idx]], pads[idx]
        for camera in samples.cameras:
            chosen = images[camera][idx] if pixels is None else torch.from_numpy(pixels[camera])
            batch[f"observation.images.{camera}"] = (chosen.float() / 255.0).contiguous(
                memory_format=torch.channels_last)
        if multitask:
            batch["task"] = [samples.instructions[i] for i in task_ids[idx].tolist()]
        return batch

    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"policy": config.type, "params": sum(p.numel() for p in policy.parameters()), "data": samples.meta,
               "instructions": samples.instructions, "train_samples": n, "val_samples": len(val_idx),
               "settings": settings, "args": {k: str(v) for k, v in vars(args).items()}}
    if not args.resume:
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    log = (args.out / "train.jsonl").open("a")
    tasks = samples.instructions if multitask else sorted({t["task"] for t in samples.meta["tasks"]})
    print(f"crt-vla-train: {config.type}, {summary['params']} params; {n} training samples, {len(val_idx)} "
          f"validation ({len(held_out)} held-out episodes); tasks: {', '.join(tasks)}; {steps_per_epoch} steps/epoch; "
          f"{'resuming at epoch ' + str(first_epoch) if args.resume else 'init ' + str(args.init or 'random')}",
          flush=True)
    start = time.monotonic()
    for epoch in range(first_epoch, args.epochs + 1):
        epoch_start = time.monotonic()
        policy.train()
        order = train_idx[torch.randperm(n, generator=generator)]
        losses, l1s = [], []
        for i in range(steps_per_epoch):
            idx = order[i * args.batch_size : (i + 1) * args.batch_size]
            pixels = None
            if corrupted is not None:
                # The same draw for every camera: a corrupted sample is corrupted in all of them, as
                # corrupt-node corrupts every image of a frame.
                pixels = {camera: augment.mix(samples.images[camera], corrupted[camera], idx.numpy(),
                                              share=args.corrupt_share, seed=args.corruption_seed, epoch=epoch,
                                              step=i)
                          for camera in samples.cameras}
            loss, info = policy.forward(batch_of(idx, pixels))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            schedule.step()
            losses.append(loss.item())
            l1s.append(info["l1"])
        row = {"epoch": epoch, "loss": float(np.mean(losses)), "l1": float(np.mean(l1s)),
               "lr": schedule.get_last_lr()[0]}
        if len(val_idx):
            row.update(validate(policy, batch_of, val_idx, args.batch_size, task_ids, samples.instructions))
        row["epoch_s"] = round(time.monotonic() - epoch_start, 1)
        row["elapsed_s"] = round(time.monotonic() - start, 1)
        pixel_policy.save_checkpoint(policy, preprocessor, postprocessor, args.out)
        save_training_state(args.out, epoch * steps_per_epoch, contiguous(optimizer), schedule)
        if args.snapshot_every and epoch % args.snapshot_every == 0:
            snapshot = args.out / "epochs" / f"{epoch:03d}"
            shutil.rmtree(snapshot, ignore_errors=True)
            pixel_policy.save_checkpoint(policy, preprocessor, postprocessor, snapshot)
        print(json.dumps(row), flush=True)
        log.write(json.dumps(row) + "\n")
        log.flush()
        if args.time_budget_min and time.monotonic() - start > 60 * args.time_budget_min:
            print(f"crt-vla-train: time budget reached after epoch {epoch}; --resume carries on", flush=True)
            break
    return 0


def contiguous(optimizer):
    """LeRobot's ``save_optimizer_state`` (safetensors) refuses strided tensors, and the Adam moments
    of the channels-last conv weights are channels-last: packed in place (the values unchanged)."""
    for state in optimizer.state.values():
        for key, value in state.items():
            if hasattr(value, "is_contiguous") and not value.is_contiguous():
                state[key] = value.contiguous()
    return optimizer


def validate(policy, batch_of, val_idx, batch_size: int, task_ids, instructions) -> dict:
    """Loss on the held-out episodes (no augmentation), in all and per task."""
    import torch

    from crt_bridge.vla.pixel_mt_policy import chunk_errors

    policy.eval()
    errors = []
    with torch.no_grad():
        for i in range(0, len(val_idx), batch_size):
            batch = batch_of(val_idx[i : i + batch_size])
            pred = policy.predict_action_chunk(batch)
            errors.append(chunk_errors(pred, batch["action"], batch.get("action_is_pad")))
    errors = torch.cat(errors)
    out = {"val_loss": float(errors.mean())}
    if task_ids is not None:
        tasks = task_ids[val_idx]
        out["val_loss_by_task"] = {instructions[t]: round(float(errors[tasks == t].mean()), 6)
                                   for t in tasks.unique().tolist()}
    return out


if __name__ == "__main__":
    sys.exit(main())
