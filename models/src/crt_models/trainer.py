"""The training loop of crt-train: data, the two models and their optimizers, one epoch, and the
validation that selects `best.safetensors`. The command line and the presets are in `train.py`.

    generator:      10 * L1 + 1 * (1 - SSIM) + 0.05 * BCE(D(G(x')), real)
                    [+ 1 * BCE(mask logits, x' != x)   with --mask-gate, ours]
    discriminator:  BCE(D(x), real) + BCE(D(G(x')), fake)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from pytorch_msssim import ssim
from torch import nn
from tqdm import tqdm

from . import discriminator as disc_mod
from . import generator as gen_mod
from .checkpoint import init_generator_from, load_training_state, save_checkpoint
from .config import IDENTITY, TrainConfig, TrainError, selection_score
from .data import Pair, PairedCrops, clean_frame_key, corruption_labels, read_split
from .metrics import corruption_mask, psnr, ssim_per_image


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


class TorchRestorer:
    """The generator as a restorer of uint8 [H,W,3] frames (edge-padded to its patch multiple)."""

    def __init__(self, generator: nn.Module, device):
        self.generator, self.device = generator, device
        self.multiple = generator.cfg.multiple

    def __call__(self, corrupted, clean):
        import numpy as np

        from .evaluate import pad_to_multiple

        h, w = corrupted.shape[:2]
        x = pad_to_multiple(corrupted, self.multiple)
        with torch.no_grad():
            tensor = torch.from_numpy(np.array(x)).permute(2, 0, 1)[None].float().div(255).to(self.device)
            y = self.generator(tensor).float().clamp(0, 1)[0].permute(1, 2, 0).cpu().numpy()[:h, :w]
        return (y * 255 + 0.5).astype(np.uint8)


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


@dataclass
class Data:
    train_pairs: list[Pair]
    val_pairs: list[Pair]
    labels: list[str]
    train_set: PairedCrops
    val_set: PairedCrops | _CenterCrop


HELD_OUT_PURPOSES = ("dev", "test")


def refuse_held_out_sets(roots: list[str]) -> None:
    """A paired set whose clean set was recorded as a dev or test set (``crt-dataset --purpose dev|test``,
    held-out scenes) is for crt-eval-restore only: a model trained on it could not be judged by it."""
    for root in roots:
        meta = Path(root) / "clean" / "meta.json"
        purpose = json.loads(meta.read_text()).get("purpose") if meta.is_file() else None
        if purpose in HELD_OUT_PURPOSES:
            raise TrainError(f"{root} is a held-out {purpose} set (its clean set's meta.json says purpose "
                             f"\"{purpose}\"): crt-eval-restore reads it, crt-train never does")


def parse_repeats(specs: list[str], labels: list[str]) -> dict[str, int]:
    """``--repeat CORRUPTION=N`` values as {corruption label: N}."""
    repeats: dict[str, int] = {}
    for spec in specs:
        label, equals, count = spec.rpartition("=")
        if not equals:
            raise TrainError(f"--repeat {spec}: expected CORRUPTION=N, e.g. gaussian-noise:0.2=3")
        if label not in labels:
            raise TrainError(f"--repeat {spec}: {label!r} is not a corruption of the training data "
                             f"({', '.join(labels)})")
        if not count.isdigit() or int(count) < 1:
            raise TrainError(f"--repeat {spec}: N must be a whole number >= 1")
        repeats[label] = int(count)
    return repeats


def repeat_pairs(pairs: list[Pair], repeats: dict[str, int]) -> list[Pair]:
    """Each pair listed as often as its corruption's repeat count (1 by default), in place: the list
    stays a function of the arguments alone, so a resumed run sees the same epochs."""
    return [p for p in pairs for _ in range(repeats.get(p.corruption, 1))]


def load_data(args: argparse.Namespace, tc: TrainConfig, gcfg, dcfg) -> Data:
    """Every paired set, split by episode (one rule: crt_models.data), labels across all."""
    refuse_held_out_sets(args.data)
    train_pairs, val_pairs = read_split(args.data, 0.2, args.seed)
    labels = corruption_labels(train_pairs + val_pairs)
    if args.identity_pairs:
        # Training side only: validation and --select stay about corrupted frames. One per frame.
        unique = {clean_frame_key(p): p for p in train_pairs}
        train_pairs += [replace(p, corrupted=p.clean, corruption=IDENTITY) for _, p in sorted(unique.items())]
        labels = labels + [IDENTITY]
    train_pairs = repeat_pairs(train_pairs, parse_repeats(args.repeat, labels))
    for what, size in (("crop", tc.crop), ("val crop", tc.val_crop)):
        if size and (size % gcfg.multiple or (what == "crop" and size % dcfg.patch)):
            raise TrainError(f"{what} {size} must be a multiple of {gcfg.multiple} (the generator) "
                             f"and {dcfg.patch} (the discriminator's patch)")
    train_set = PairedCrops(train_pairs, labels, tc.crop, multiple=max(gcfg.multiple, dcfg.patch), seed=args.seed,
                            cache=args.cache)
    val_set = PairedCrops(val_pairs, labels, None, multiple=gcfg.multiple, seed=args.seed, cache=args.cache)
    val_view = _CenterCrop(val_set, tc.val_crop) if tc.val_crop else val_set
    return Data(train_pairs, val_pairs, labels, train_set, val_view)


class Trainer:
    """The models, their optimizers and the run's state; one method per stage of an epoch."""

    def __init__(self, args: argparse.Namespace, tc: TrainConfig, device, amp_dtype, rank: int, world: int,
                 data: Data, gcfg, dcfg, extra: dict):
        self.args, self.tc, self.device, self.amp_dtype = args, tc, device, amp_dtype
        self.rank, self.world, self.main_proc = rank, world, rank == 0
        self.data, self.extra = data, extra
        self.out = Path(args.out)
        self.generator = gen_mod.build_generator(gcfg).to(device)
        self.discriminator = disc_mod.CRTDiscriminator(dcfg).to(device)
        self.opt_g = torch.optim.AdamW(self.generator.parameters(), lr=tc.lr, betas=tc.betas,
                                       weight_decay=tc.weight_decay)
        self.opt_d = torch.optim.AdamW(self.discriminator.parameters(), lr=tc.lr_d or tc.lr, betas=tc.betas,
                                       weight_decay=tc.weight_decay)
        self.state = {"epoch": 0, "batch": 0, "step": 0, "best_psnr": -math.inf, "best_score": -math.inf,
                      "elapsed_s": 0.0}
        self.bce = nn.BCEWithLogitsLoss()
        self.history: list[dict] = []
        self.probe = None
        self.policy_loss = None
        if args.policy:
            from .fidelity import PolicyProbe

            self.probe = PolicyProbe(args.policy)
            if tc.lambda_policy:
                from .policy_loss import PolicyLoss

                self.policy_loss = PolicyLoss(self.probe)

    def restore(self) -> None:
        """--init-from (a new run seeded by other weights) or --resume (this run's last checkpoint)."""
        args, last = self.args, self.out / "last.safetensors"
        if args.init_from and not (args.resume and last.exists()):
            init_generator_from(args.init_from, self.generator, self.discriminator)
            if self.main_proc:
                print(f"crt-train: initialised from {args.init_from}")
        if args.resume and last.exists():
            saved = load_training_state(last, self.generator, self.discriminator, self.opt_g, self.opt_d)
            self.state.update(saved)
            if "best_score" not in saved and args.select == "mean":  # a run from before --select
                self.state["best_score"] = self.state["best_psnr"]
            if self.main_proc:
                s = self.state
                print(f"crt-train: resumed {last} at epoch {s['epoch']} batch {s['batch']} step {s['step']}")
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.generator = DDP(self.generator, device_ids=ids)
            self.discriminator = DDP(self.discriminator, device_ids=ids)

    def checkpoint(self, path: Path) -> None:
        self.state["elapsed_s"] = time.monotonic() - self.t_start
        save_checkpoint(path, _unwrap(self.generator), preset=self.args.preset,
                        discriminator=_unwrap(self.discriminator), opt_g=self.opt_g, opt_d=self.opt_d,
                        state=self.state, extra=self.extra)

    def lr_at(self, step: int) -> float:
        tc = self.tc
        return tc.lr * min(1.0, (step + 1) / tc.warmup_steps) if tc.warmup_steps else tc.lr

    def autocast(self):
        return torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp_dtype is not None)

    def batch_step(self, items: list, b: int, n_batches: int, pairs: list[Pair] | None = None) -> dict:
        """One micro-batch: discriminator then generator losses, an optimizer step every
        `accumulation` micro-batches; returns the losses. ``pairs``: the items' pairs (the policy
        loss reads their states and instructions)."""
        tc, adversarial = self.tc, not self.args.no_adversarial
        corrupted = torch.stack([it[0] for it in items]).to(self.device, non_blocking=True)
        clean = torch.stack([it[1] for it in items]).to(self.device, non_blocking=True)
        micro = b % tc.accumulation
        if micro == 0:
            for g in self.opt_g.param_groups:
                g["lr"] = self.lr_at(self.state["step"])
            for g in self.opt_d.param_groups:
                g["lr"] = (tc.lr_d or tc.lr) * self.lr_at(self.state["step"]) / tc.lr
        with self.autocast():
            restored, mask_logits = self.generator(corrupted, return_mask_logits=True)
        restored = restored.float()
        # --- discriminator: real clean frames vs restored ones
        if adversarial:
            with self.autocast():
                d_real = self.discriminator(clean).float()
                d_fake = self.discriminator(restored.detach()).float()
            loss_d = self.bce(d_real, torch.ones_like(d_real)) + self.bce(d_fake, torch.zeros_like(d_fake))
            (loss_d / tc.accumulation).backward()
        # --- generator
        l1 = F.l1_loss(restored, clean)
        l_ssim = 1.0 - ssim(restored, clean, data_range=1.0, size_average=True)
        loss_g = tc.lambda_l1 * l1 + tc.lambda_ssim * l_ssim
        if mask_logits is not None:
            l_mask = F.binary_cross_entropy_with_logits(mask_logits.float(), corruption_mask(corrupted, clean))
            loss_g = loss_g + tc.lambda_mask * l_mask
        if self.policy_loss is not None:
            l_policy = self.policy_loss(restored, clean, pairs)
            loss_g = loss_g + tc.lambda_policy * l_policy
        if adversarial:
            for p in self.discriminator.parameters():
                p.requires_grad_(False)
            with self.autocast():
                d_gen = self.discriminator(restored).float()
            for p in self.discriminator.parameters():
                p.requires_grad_(True)
            l_adv = self.bce(d_gen, torch.ones_like(d_gen))
            loss_g = loss_g + tc.lambda_adv * l_adv
        (loss_g / tc.accumulation).backward()
        if micro == tc.accumulation - 1 or b == n_batches - 1:
            torch.nn.utils.clip_grad_norm_(self.generator.parameters(), 1.0)
            self.opt_g.step()
            self.opt_g.zero_grad(set_to_none=True)
            if adversarial:
                torch.nn.utils.clip_grad_norm_(self.discriminator.parameters(), 1.0)
                self.opt_d.step()
            self.opt_d.zero_grad(set_to_none=True)
            self.state["step"] += 1
        losses = {"g": loss_g.item(), "l1": l1.item(), "ssim": 1 - l_ssim.item()}
        if adversarial:
            losses |= {"d": loss_d.item(), "adv": l_adv.item()}
        if mask_logits is not None:
            losses["mask"] = l_mask.item()
        if self.policy_loss is not None:
            losses["policy"] = l_policy.item()
        return losses

    def out_of_budget(self) -> bool:
        args, elapsed_min = self.args, (time.monotonic() - self.t_start) / 60
        return bool((args.max_steps and self.state["step"] >= args.max_steps)
                    or (args.time_budget_min and elapsed_min >= args.time_budget_min))

    def epoch(self) -> tuple[dict, bool, bool]:
        """The rest of the current epoch (from the saved batch on); returns the running losses,
        whether the epoch completed and whether the run must stop."""
        tc, args, state, train_set = self.tc, self.args, self.state, self.data.train_set
        epoch = state["epoch"]
        train_set.set_epoch(epoch)
        perm = torch.randperm(len(train_set), generator=torch.Generator().manual_seed(args.seed * 1000 + epoch))
        perm = perm[self.rank :: self.world].tolist()
        n_batches = len(perm) // tc.batch_size
        if n_batches == 0:
            raise TrainError(f"{len(perm)} training pairs per process < batch size {tc.batch_size}")
        bar = tqdm(range(state["batch"], n_batches), initial=state["batch"], total=n_batches,
                   disable=not self.main_proc or args.quiet, desc=f"epoch {epoch + 1}/{tc.epochs}",
                   dynamic_ncols=True, mininterval=2.0)
        running: dict[str, float] = {}
        stop = False
        for b in bar:
            indices = perm[b * tc.batch_size : (b + 1) * tc.batch_size]
            items = [train_set[i] for i in indices]
            losses = self.batch_step(items, b, n_batches, [train_set.pairs[i] for i in indices])
            for k, v in losses.items():
                running[k] = 0.9 * running.get(k, v) + 0.1 * v
            self.history.append(losses)
            state["batch"] = b + 1
            if self.main_proc and b % 10 == 0:
                bar.set_postfix({k: f"{v:.3f}" for k, v in running.items()}, refresh=False)
            if self.out_of_budget():
                stop = True
                break
            if self.main_proc and (time.monotonic() - self.t_ckpt) / 60 >= args.ckpt_minutes:
                self.checkpoint(self.out / "last.safetensors")
                self.t_ckpt = time.monotonic()
        bar.close()
        epoch_done = state["batch"] >= n_batches
        if epoch_done:
            state["epoch"] += 1
            state["batch"] = 0
        return running, epoch_done, stop

    def validate_and_select(self, epoch: int, running: dict, epoch_done: bool) -> None:
        """Validation metrics to metrics.jsonl, best.safetensors when the selection score improves,
        last.safetensors always."""
        state, out = self.state, self.out
        metrics = evaluate(_unwrap(self.generator), self.data.val_set, self.device, self.amp_dtype,
                           self.tc.val_limit)
        if self.probe is not None and metrics:
            metrics["action_fidelity"] = self.action_fidelity()
        rec = {"epoch": epoch + 1, "epoch_complete": epoch_done, "step": state["step"],
               "elapsed_min": round((time.monotonic() - self.t_start) / 60, 2),
               "train": {k: round(v, 4) for k, v in running.items()}, "val": metrics}
        with open(out / "metrics.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        if metrics:
            line = "  ".join(f"{k} {v['psnr']:.2f}dB/{v['ssim']:.3f} (in {v['psnr_in']:.2f})"
                             for k, v in metrics.items() if k != "action_fidelity")
            print(f"crt-train: epoch {epoch + 1} step {state['step']} val PSNR/SSIM: {line}", flush=True)
            state["best_psnr"] = max(state["best_psnr"], metrics["mean"]["psnr"])
            score = selection_score(metrics, self.args.select)
            if score > state["best_score"]:
                state["best_score"] = score
                with open(out / "best.json", "w") as f:
                    json.dump({"epoch": epoch + 1, "select": self.args.select, "score": score}, f)
                self.checkpoint(out / "best.safetensors")
        self.checkpoint(out / "last.safetensors")
        self.t_ckpt = time.monotonic()

    def action_fidelity(self) -> dict[str, float | None]:
        """The policy's action fidelity through the generator on the validation side of the split,
        per corruption (and on the clean frames, logged, not selected on)."""
        from .evaluate import CLEAN_ROW
        from .evaluate import evaluate as score_restorers

        generator = _unwrap(self.generator)
        generator.eval()
        try:
            results = score_restorers(self.args.data, {"crt": TorchRestorer(generator, self.device)},
                                      limit=self.args.fidelity_limit, seed=self.args.seed, split="val",
                                      probe=self.probe)
        finally:
            generator.train()
        fidelity = {label: cells["crt"].get("action_fidelity") for label, cells in results.items()}
        return {label: value for label, value in fidelity.items() if label != CLEAN_ROW} | {
            "clean": fidelity.get(CLEAN_ROW)}

    def run(self) -> dict:
        self.t_start = time.monotonic() - self.state["elapsed_s"]
        self.t_ckpt = time.monotonic()
        stop = False
        while self.state["epoch"] < self.tc.epochs and not stop:
            epoch = self.state["epoch"]
            running, epoch_done, stop = self.epoch()
            if self.main_proc:
                self.validate_and_select(epoch, running, epoch_done)
        return {"history": self.history, "state": self.state}
