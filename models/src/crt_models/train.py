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
import os
import sys
from dataclasses import asdict, replace
from pathlib import Path

import torch

from . import discriminator as disc_mod
from . import generator as gen_mod
from .config import IDENTITY, SELECTION_RULES, TRAIN_PRESETS, TrainConfig, TrainError
from .trainer import Trainer, load_data, setup_distributed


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
    ap.add_argument("--repeat", action="append", default=[], metavar="CORRUPTION=N",
                    help="list one corruption's training pairs N times per epoch (e.g. gaussian-noise:0.2=3; each "
                         "repeat gets its own crop): a corruption learned at the rate of its share gets more of it")
    ap.add_argument("--select", choices=SELECTION_RULES, default="mean",
                    help="best.safetensors: highest mean val PSNR, highest worst per-corruption gain over the input, "
                    "or lowest worst per-corruption action fidelity of --policy")
    ap.add_argument("--policy", help="a LeRobot policy's path: its action fidelity on the validation frames is logged "
                    "every epoch (and selects with --select action-fidelity)")
    ap.add_argument("--fidelity-limit", type=int, default=30, help="validation frames per corruption for it")
    ap.add_argument("--lambda-policy", type=float, default=None,
                    help="weight of the policy loss: how far the restored frame moves --policy's action from its "
                         "action on the clean frame (ours; whole frames only, --crop 0). Default 0: off")
    ap.add_argument("--amp", choices=["bf16", "none"], default="bf16",
                    help="bf16 autocast (GPU; also faster for ViTs on AMX CPUs) or fp32")
    ap.add_argument("--no-adversarial", action="store_true", help="ablation: L1 + SSIM only")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--cache", action="store_true", help="keep decoded frames in memory")
    ap.add_argument("--training-data-note", default=None, help="provenance note stored in checkpoints")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    return ap


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The preset with the command line's overrides (0 means "none" for the optional sizes)."""
    over = {k: getattr(args, k) for k in ("epochs", "lr", "batch_size", "accumulation") if getattr(args, k)}
    if args.crop is not None:
        over["crop"] = args.crop or None
    if args.val_limit is not None:
        over["val_limit"] = args.val_limit or None
    if args.val_crop is not None:
        over["val_crop"] = args.val_crop or None
    if args.lambda_mask is not None:
        over["lambda_mask"] = args.lambda_mask
    if args.lambda_policy is not None:
        over["lambda_policy"] = args.lambda_policy
    return replace(TRAIN_PRESETS[args.preset], **over)


def train(argv: list[str] | None = None) -> dict:
    """One run of crt-train (the command line in ``argv``); returns the loss history and the state."""
    args = build_parser().parse_args(argv)
    if args.select == "action-fidelity" and not args.policy:
        raise TrainError("--select action-fidelity needs --policy (the policy whose actions it compares)")
    tc = train_config(args)
    if tc.lambda_policy:
        if not args.policy:
            raise TrainError("--lambda-policy needs --policy (the frozen policy whose actions it compares)")
        if tc.crop:
            raise TrainError("--lambda-policy needs whole frames (--crop 0): a policy does not act on a crop")
    if args.threads:
        torch.set_num_threads(args.threads)
    rank, world, device = setup_distributed()
    torch.manual_seed(args.seed + rank)
    amp_dtype = torch.bfloat16 if args.amp == "bf16" else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gcfg = gen_mod.get_config(args.preset, **({"mask_gate": True} if args.mask_gate else {}))
    dcfg = disc_mod.get_config(args.preset)
    data = load_data(args, tc, gcfg, dcfg)
    extra = {
        "training_data": args.training_data_note or ";".join(str(Path(d)) for d in args.data),
        "corruptions": [label for label in data.labels if label != IDENTITY],
        "identity_pairs": args.identity_pairs,
        "train_pairs": len(data.train_pairs),
        "val_pairs": len(data.val_pairs),
        "train_config": asdict(tc),
        "init_from": args.init_from,
        "select": args.select,
        "argv": sys.argv[1:] if argv is None else argv,
    }
    trainer = Trainer(args, tc, device, amp_dtype, rank, world, data, gcfg, dcfg, extra)
    trainer.restore()
    if rank == 0:
        (out / "config.json").write_text(json.dumps({"generator": gcfg.to_dict(), "discriminator": dcfg.to_dict(),
                                                     **extra}, indent=2, default=str))
        print(f"crt-train: {len(data.train_pairs)} train / {len(data.val_pairs)} val pairs, corruptions "
              f"{data.labels}, generator {gen_mod.count_parameters(trainer.generator) / 1e6:.2f} M params, "
              f"device {device}, world {world}, amp {args.amp}")
    result = trainer.run()
    if world > 1:
        import torch.distributed as dist

        dist.destroy_process_group()
    return result



def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        train(argv)
    except (TrainError, FileNotFoundError) as err:
        print(f"crt-train: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
