"""`crt-train`: adversarial training of the CRT generator (paper section III-C).

    generator:      10 * L1 + 1 * (1 - SSIM) + 0.05 * BCE(D(G(x')), real)
                    [+ 1 * BCE(mask logits, x' != x)   with --mask-gate, ours]
    discriminator:  BCE(D(x), real) + BCE(D(G(x')), fake)

AdamW for both, gradient accumulation, a seeded 80/20 split by episode, resumable safetensors
checkpoints (`OUT/last.safetensors` every epoch and every `--ckpt-minutes`, `OUT/best.safetensors`
at the best validation PSNR), a tqdm progress bar, and validation PSNR/SSIM per corruption type
each epoch (`OUT/metrics.jsonl`). SSIM is pytorch-msssim's.

    crt-train --preset cpu-small --data models/data/metaworld-pairs --out models/runs/metaworld \
        --time-budget-min 30
    crt-train --preset metaworld --data pairs/ --out runs/mw            # paper scale (Table II)
    torchrun --nproc-per-node 4 -m crt_models.train --preset libero ...  # DDP, same script
    crt-train ... --resume                                               # continue OUT/last.safetensors
    crt-train ... --mask-gate --init-from runs/a/best.safetensors --select worst-gain

Table II of the paper (LIBERO / Meta-World): epochs 30 / 37, lr 1e-4 / 7e-4, batch 12 / 8,
accumulation 12 / 32: the `libero` and `metaworld` presets. `cpu-small` trains on random crops of
the frames (the generator runs at any multiple of its patch, so it restores full frames after).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from pytorch_msssim import ssim
from torch import nn
from tqdm import tqdm

from . import discriminator as disc_mod
from . import generator as gen_mod
from .checkpoint import init_generator_from, load_training_state, save_checkpoint
from .data import Pair, PairedCrops, clean_frame_key, corruption_labels, read_pairs, split_pairs


# -------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    lr: float = 1e-4
    batch_size: int = 12
    accumulation: int = 12
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.5, 0.999)
    lr_d: float | None = None  # discriminator lr (default: lr)
    crop: int | None = None  # None: whole frames
    lambda_l1: float = 10.0
    lambda_ssim: float = 1.0
    lambda_adv: float = 0.05
    lambda_mask: float = 1.0  # the mask gate's BCE (only with a mask-gated generator)
    warmup_steps: int = 0
    val_limit: int | None = None  # validation pairs per epoch (None: all)
    val_crop: int | None = None  # center crop for validation (None: whole frames)


TRAIN_PRESETS: dict[str, TrainConfig] = {
    "tiny": TrainConfig(epochs=1, lr=2e-3, batch_size=4, accumulation=1, crop=32, val_limit=8),
    "cpu-small": TrainConfig(epochs=1000, lr=6e-4, batch_size=8, accumulation=1, crop=96, warmup_steps=100,
                             val_limit=60),
    # Paper Table II.
    "libero": TrainConfig(epochs=30, lr=1e-4, batch_size=12, accumulation=12),
    "metaworld": TrainConfig(epochs=37, lr=7e-4, batch_size=8, accumulation=32),
}


# ------------------------------------------------------------------------------------- metrics
# A pixel counts as corrupted when any channel differs from the clean frame by more than half a
# u8 level (the frames are 8-bit, so "differs at all").
MASK_DIFFERENCE = 0.5 / 255


IDENTITY = "none"  # the label of --identity-pairs' clean -> clean pairs


def corruption_mask(corrupted: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """[B,1,H,W] 1.0 where the corrupted frame differs from the clean one: the mask gate's target."""
    return ((corrupted - clean).abs().amax(1, keepdim=True) > MASK_DIFFERENCE).float()


def selection_score(metrics: dict, rule: str) -> float:
    """What `best.safetensors` maximises: the mean validation PSNR, or the smallest gain over the
    corrupted input among the corruption types (a model that hurts one corruption scores low)."""
    if rule == "mean":
        return metrics["mean"]["psnr"]
    return min(v["psnr"] - v["psnr_in"] for k, v in metrics.items() if k != "mean")


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-image PSNR in dB for images in [0,1] ([B] tensor)."""
    mse = (pred.float() - target.float()).pow(2).flatten(1).mean(1).clamp_min(1e-10)
    return 10.0 * torch.log10(1.0 / mse)


def ssim_per_image(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return ssim(pred.float(), target.float(), data_range=1.0, size_average=False)


# ---------------------------------------------------------------------------------- distributed
def setup_distributed() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1:
        import torch.distributed as dist

        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            return rank, world, torch.device("cuda", local)
        return rank, world, torch.device("cpu")
    return 0, 1, torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _unwrap(m: nn.Module) -> nn.Module:
    return m.module if hasattr(m, "module") else m


# ------------------------------------------------------------------------------------ training
def evaluate(generator: nn.Module, dataset: PairedCrops, device, amp_dtype, limit: int | None) -> dict:
    """PSNR/SSIM of the restored and of the corrupted input, per corruption label."""
    generator.eval()
    sums: dict[str, dict[str, float]] = {}
    n = len(dataset) if limit is None else min(limit, len(dataset))
    # Spread a limited evaluation over all corruptions, not the first few of the list.
    idx = torch.linspace(0, len(dataset) - 1, n).round().long().tolist() if n else []
    with torch.no_grad():
        for i in idx:
            corrupted, clean, label = dataset[i]
            corrupted, clean = corrupted[None].to(device), clean[None].to(device)
            with torch.autocast(device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
                restored = generator(corrupted)
            restored = restored.float().clamp(0, 1)
            s = sums.setdefault(dataset.labels[label], {"n": 0, "psnr": 0.0, "ssim": 0.0, "psnr_in": 0.0,
                                                       "ssim_in": 0.0})
            s["n"] += 1
            s["psnr"] += psnr(restored, clean).item()
            s["ssim"] += ssim_per_image(restored, clean).item()
            s["psnr_in"] += psnr(corrupted, clean).item()
            s["ssim_in"] += ssim_per_image(corrupted, clean).item()
    generator.train()
    out = {k: {m: v[m] / v["n"] for m in ("psnr", "ssim", "psnr_in", "ssim_in")} | {"n": v["n"]}
           for k, v in sorted(sums.items())}
    if out:
        out["mean"] = {m: sum(v[m] for v in out.values()) / len(out) for m in ("psnr", "ssim", "psnr_in", "ssim_in")}
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="crt-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu-small", choices=sorted(gen_mod.PRESETS),
                    help="generator, discriminator and training preset")
    ap.add_argument("--data", action="append", required=True, help="a paired-set directory (repeatable)")
    ap.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl)")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--accumulation", type=int)
    ap.add_argument("--crop", type=int, help="random crop size (0: whole frames)")
    ap.add_argument("--val-limit", type=int, help="validation pairs per epoch (0: all)")
    ap.add_argument("--val-crop", type=int, help="center-crop validation frames (0: whole frames)")
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many optimizer steps")
    ap.add_argument("--time-budget-min", type=float, default=None, help="stop (checkpointed) after this long")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.safetensors")
    ap.add_argument("--init-from", default=None, metavar="CKPT",
                    help="start a new run from another run's weights (a plain generator may seed a mask-gated one)")
    ap.add_argument("--mask-gate", action="store_true",
                    help="generator gates its correction by a predicted corruption mask, supervised by x' != x")
    ap.add_argument("--lambda-mask", type=float, default=None, help="weight of the mask BCE (default 1)")
    ap.add_argument("--identity-pairs", action="store_true",
                    help="also train on clean -> clean pairs (each training episode's clean frames once), so a "
                         "mask gate learns to stay shut on frames with nothing to restore")
    ap.add_argument("--select", choices=["mean", "worst-gain"], default="mean",
                    help="best.safetensors: highest mean val PSNR, or highest worst per-corruption gain over the input")
    ap.add_argument("--amp", choices=["bf16", "none"], default="bf16",
                    help="bf16 autocast (GPU; also faster for ViTs on AMX CPUs) or fp32")
    ap.add_argument("--no-adversarial", action="store_true", help="ablation: L1 + SSIM only")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--cache", action="store_true", help="keep decoded frames in memory")
    ap.add_argument("--training-data-note", default=None, help="provenance note stored in checkpoints")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    return ap


def train(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    tc = TRAIN_PRESETS[args.preset]
    over = {k: getattr(args, k) for k in ("epochs", "lr", "batch_size", "accumulation") if getattr(args, k)}
    if args.crop is not None:
        over["crop"] = args.crop or None
    if args.val_limit is not None:
        over["val_limit"] = args.val_limit or None
    if args.val_crop is not None:
        over["val_crop"] = args.val_crop or None
    if args.lambda_mask is not None:
        over["lambda_mask"] = args.lambda_mask
    tc = replace(tc, **over)

    if args.threads:
        torch.set_num_threads(args.threads)
    rank, world, device = setup_distributed()
    main_proc = rank == 0
    torch.manual_seed(args.seed + rank)
    amp_dtype = torch.bfloat16 if args.amp == "bf16" else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # Data: every paired set, split 80/20 each, labels across all.
    train_pairs, val_pairs = [], []
    for d in args.data:
        tr, va = split_pairs(read_pairs(d), 0.2, args.seed)
        train_pairs += tr
        val_pairs += va
    labels = corruption_labels(train_pairs + val_pairs)
    if args.identity_pairs:
        # Training side only: validation and --select stay about corrupted frames. One per frame.
        unique = {clean_frame_key(p): p for p in train_pairs}
        train_pairs += [Pair(p.clean, p.clean, IDENTITY, p.group) for _, p in sorted(unique.items())]
        labels = labels + [IDENTITY]
    gcfg = gen_mod.get_config(args.preset, **({"mask_gate": True} if args.mask_gate else {}))
    dcfg = disc_mod.get_config(args.preset)
    for what, size in (("crop", tc.crop), ("val crop", tc.val_crop)):
        if size and (size % gcfg.patch or (what == "crop" and size % dcfg.patch)):
            raise SystemExit(f"crt-train: {what} {size} must be a multiple of the patches {gcfg.patch}, {dcfg.patch}")
    train_set = PairedCrops(train_pairs, labels, tc.crop, multiple=max(gcfg.patch, dcfg.patch), seed=args.seed,
                            cache=args.cache)
    val_set = PairedCrops(val_pairs, labels, None, multiple=gcfg.patch, seed=args.seed, cache=args.cache)
    if tc.val_crop:
        val_set = _CenterCrop(val_set, tc.val_crop)

    generator = gen_mod.CRTGenerator(gcfg).to(device)
    discriminator = disc_mod.CRTDiscriminator(dcfg).to(device)
    opt_g = torch.optim.AdamW(generator.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay)
    opt_d = torch.optim.AdamW(discriminator.parameters(), lr=tc.lr_d or tc.lr, betas=tc.betas,
                              weight_decay=tc.weight_decay)
    state = {"epoch": 0, "batch": 0, "step": 0, "best_psnr": -math.inf, "best_score": -math.inf,
             "elapsed_s": 0.0}
    last = out / "last.safetensors"
    if args.init_from and not (args.resume and last.exists()):
        init_generator_from(args.init_from, generator, discriminator)
        if main_proc:
            print(f"crt-train: initialised from {args.init_from}")
    if args.resume and last.exists():
        saved = load_training_state(last, generator, discriminator, opt_g, opt_d)
        state.update(saved)
        if "best_score" not in saved and args.select == "mean":  # a run from before --select
            state["best_score"] = state["best_psnr"]
        if main_proc:
            print(f"crt-train: resumed {last} at epoch {state['epoch']} batch {state['batch']} step {state['step']}")
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [device.index] if device.type == "cuda" else None
        generator = DDP(generator, device_ids=ids)
        discriminator = DDP(discriminator, device_ids=ids)

    extra = {
        "training_data": args.training_data_note or ";".join(str(Path(d)) for d in args.data),
        "corruptions": [label for label in labels if label != IDENTITY],
        "identity_pairs": args.identity_pairs,
        "train_pairs": len(train_pairs),
        "val_pairs": len(val_pairs),
        "train_config": asdict(tc),
        "init_from": args.init_from,
        "select": args.select,
        "argv": sys.argv[1:] if argv is None else argv,
    }
    if main_proc:
        (out / "config.json").write_text(json.dumps({"generator": gcfg.to_dict(), "discriminator": dcfg.to_dict(),
                                                     **extra}, indent=2, default=str))
        print(f"crt-train: {len(train_pairs)} train / {len(val_pairs)} val pairs, corruptions {labels}, "
              f"generator {gen_mod.count_parameters(generator) / 1e6:.2f} M params, device {device}, "
              f"world {world}, amp {args.amp}")

    bce = nn.BCEWithLogitsLoss()
    t_start = time.monotonic() - state["elapsed_s"]
    t_ckpt = time.monotonic()
    stop = False
    history: list[dict] = []

    def checkpoint(path: Path):
        state["elapsed_s"] = time.monotonic() - t_start
        save_checkpoint(path, _unwrap(generator), preset=args.preset, discriminator=_unwrap(discriminator),
                        opt_g=opt_g, opt_d=opt_d, state=state, extra=extra)

    def lr_at(step: int) -> float:
        return tc.lr * min(1.0, (step + 1) / tc.warmup_steps) if tc.warmup_steps else tc.lr

    while state["epoch"] < tc.epochs and not stop:
        epoch = state["epoch"]
        train_set.set_epoch(epoch)
        perm = torch.randperm(len(train_set), generator=torch.Generator().manual_seed(args.seed * 1000 + epoch))
        perm = perm[rank::world].tolist()
        n_batches = len(perm) // tc.batch_size
        if n_batches == 0:
            raise SystemExit(f"crt-train: {len(perm)} training pairs per process < batch size {tc.batch_size}")
        bar = tqdm(range(state["batch"], n_batches), initial=state["batch"], total=n_batches, disable=not main_proc
                   or args.quiet, desc=f"epoch {epoch + 1}/{tc.epochs}", dynamic_ncols=True, mininterval=2.0)
        running = {}
        for b in bar:
            items = [train_set[i] for i in perm[b * tc.batch_size : (b + 1) * tc.batch_size]]
            corrupted = torch.stack([it[0] for it in items]).to(device, non_blocking=True)
            clean = torch.stack([it[1] for it in items]).to(device, non_blocking=True)
            micro = b % tc.accumulation
            if micro == 0:
                for g in opt_g.param_groups:
                    g["lr"] = lr_at(state["step"])
                for g in opt_d.param_groups:
                    g["lr"] = (tc.lr_d or tc.lr) * lr_at(state["step"]) / tc.lr
            with torch.autocast(device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
                restored, mask_logits = generator(corrupted, return_mask_logits=True)
            restored = restored.float()
            # --- discriminator: real clean frames vs restored ones
            if not args.no_adversarial:
                with torch.autocast(device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
                    d_real = discriminator(clean).float()
                    d_fake = discriminator(restored.detach()).float()
                loss_d = bce(d_real, torch.ones_like(d_real)) + bce(d_fake, torch.zeros_like(d_fake))
                (loss_d / tc.accumulation).backward()
            # --- generator
            l1 = F.l1_loss(restored, clean)
            l_ssim = 1.0 - ssim(restored, clean, data_range=1.0, size_average=True)
            loss_g = tc.lambda_l1 * l1 + tc.lambda_ssim * l_ssim
            if mask_logits is not None:
                l_mask = F.binary_cross_entropy_with_logits(mask_logits.float(), corruption_mask(corrupted, clean))
                loss_g = loss_g + tc.lambda_mask * l_mask
            if not args.no_adversarial:
                for p in discriminator.parameters():
                    p.requires_grad_(False)
                with torch.autocast(device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
                    d_gen = discriminator(restored).float()
                for p in discriminator.parameters():
                    p.requires_grad_(True)
                l_adv = bce(d_gen, torch.ones_like(d_gen))
                loss_g = loss_g + tc.lambda_adv * l_adv
            (loss_g / tc.accumulation).backward()
            if micro == tc.accumulation - 1 or b == n_batches - 1:
                torch.nn.utils.clip_grad_norm_(generator.parameters(), 1.0)
                opt_g.step()
                opt_g.zero_grad(set_to_none=True)
                if not args.no_adversarial:
                    torch.nn.utils.clip_grad_norm_(discriminator.parameters(), 1.0)
                    opt_d.step()
                opt_d.zero_grad(set_to_none=True)
                state["step"] += 1
            vals = {"g": loss_g.item(), "l1": l1.item(), "ssim": 1 - l_ssim.item()}
            if not args.no_adversarial:
                vals |= {"d": loss_d.item(), "adv": l_adv.item()}
            if mask_logits is not None:
                vals["mask"] = l_mask.item()
            for k, v in vals.items():
                running[k] = 0.9 * running.get(k, v) + 0.1 * v
            history.append(vals)
            state["batch"] = b + 1
            if main_proc and b % 10 == 0:
                bar.set_postfix({k: f"{v:.3f}" for k, v in running.items()}, refresh=False)
            elapsed_min = (time.monotonic() - t_start) / 60
            if (args.max_steps and state["step"] >= args.max_steps) or (
                args.time_budget_min and elapsed_min >= args.time_budget_min
            ):
                stop = True
                break
            if main_proc and (time.monotonic() - t_ckpt) / 60 >= args.ckpt_minutes:
                checkpoint(last)
                t_ckpt = time.monotonic()
        bar.close()
        epoch_done = state["batch"] >= n_batches
        if epoch_done:
            state["epoch"] += 1
            state["batch"] = 0
        if main_proc:
            metrics = evaluate(_unwrap(generator), val_set, device, amp_dtype, tc.val_limit)
            rec = {"epoch": epoch + 1, "epoch_complete": epoch_done, "step": state["step"],
                   "elapsed_min": round((time.monotonic() - t_start) / 60, 2),
                   "train": {k: round(v, 4) for k, v in running.items()}, "val": metrics}
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(rec) + "\n")
            if metrics:
                line = "  ".join(f"{k} {v['psnr']:.2f}dB/{v['ssim']:.3f} (in {v['psnr_in']:.2f})"
                                 for k, v in metrics.items())
                print(f"crt-train: epoch {epoch + 1} step {state['step']} val PSNR/SSIM: {line}", flush=True)
                state["best_psnr"] = max(state["best_psnr"], metrics["mean"]["psnr"])
                score = selection_score(metrics, args.select)
                if score > state["best_score"]:
                    state["best_score"] = score
                    with open(out / "best.json", "w") as f:
                        json.dump({"epoch": epoch + 1, "select": args.select, "score": score}, f)
                    checkpoint(out / "best.safetensors")
            checkpoint(last)
            t_ckpt = time.monotonic()
    if world > 1:
        import torch.distributed as dist

        dist.destroy_process_group()
    return {"history": history, "state": state}


class _CenterCrop:
    """Validation on a center crop (a multiple of the patch) when whole frames are too slow."""

    def __init__(self, ds: PairedCrops, size: int):
        self.ds, self.size, self.labels = ds, size, ds.labels

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i):
        a, b, label = self.ds[i]
        h, w = a.shape[-2:]
        s = min(self.size, h, w)
        top, left = (h - s) // 2, (w - s) // 2
        return a[:, top : top + s, left : left + s], b[:, top : top + s, left : left + s], label


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    train(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
