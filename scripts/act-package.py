#!/usr/bin/env python3
"""One lerobot-train ACT checkpoint as a shipped checkpoint folder with its provenance (issue #14).

    scripts/act-package.py RUN STEP OUT [--dev DEV_DIR]
    scripts/act-package.py runs/vla/act-mt10near 004000 sim-bridge/checkpoints/metaworld-mt10near-act \\
        --dev runs/vla/act-mt10near-dev

OUT gets the checkpoint's own files (LeRobot's config, safetensors weights and processors, its
train_config.json) and ``provenance/``:

- ``training.json``: what the protocol runner reads to stand the camera where the demonstrations'
  stood (``data.camera_placement``), the merged dataset's record (crt-vla-merge's, without its
  episode lists, which are in train_config.json), and the run's settings;
- ``train.jsonl``: lerobot-train's logged training loss, one line per ``log_freq`` steps. Its log
  prints steps past 999 rounded ("1K"), so each line's step is its position times ``log_freq``,
  checked against the exact figure wherever the log gives one;
- ``heldout.jsonl`` (crt-vla-heldout's lines, when RUN has them) and ``dev/STEP/`` (each dev run's
  results.json and table.md, when --dev names them).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

LOG_LINE = re.compile(r"ot_train\.py:\d+ step:(\S+) smpl:\S+ ep:\S+ epch:(\S+) loss:(\S+) grdn:(\S+) lr:(\S+) "
                      r"updt_s:(\S+) data_s:(\S+)")


def loss_curve(log_text: str, log_freq: int) -> list[dict]:
    rows = []
    for n, match in enumerate(LOG_LINE.finditer(log_text), start=1):
        printed, epoch, loss, grad_norm, lr, update_s, data_s = match.groups()
        step = n * log_freq
        if printed.isdigit() and int(printed) != step:
            raise ValueError(f"log line {n} prints step {printed}, expected {step}: a resumed or second run?")
        rows.append({"step": step, "epoch": float(epoch), "loss": float(loss), "grad_norm": float(grad_norm),
                     "lr": float(lr), "update_s": float(update_s), "data_s": float(data_s)})
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("step")
    p.add_argument("out", type=Path)
    p.add_argument("--log", type=Path, default=Path("runs/act-train.log"), help="lerobot-train's output")
    p.add_argument("--dev", type=Path, default=None, help="the dev runs' folder (one STEP/ per checkpoint)")
    args = p.parse_args()

    model = args.run / "checkpoints" / args.step / "pretrained_model"
    config = json.loads((model / "train_config.json").read_text())
    data_root = Path(config["dataset"]["root"])
    merge = json.loads((data_root / "merge.json").read_text())
    if args.out.exists():
        raise SystemExit(f"{args.out} exists: package into a new folder")
    shutil.copytree(model, args.out)
    provenance = args.out / "provenance"
    provenance.mkdir()

    merge_summary = {k: v for k, v in merge.items() if k not in ("train_episodes", "held_out_episodes")}
    training = {
        "policy": config["policy"]["type"], "trainer": "lerobot-train", "checkpoint_step": int(args.step),
        "data": {"root": str(data_root), "repo_id": merge["repo_id"], "camera_placement": merge["camera_placement"],
                 "episodes": merge["episodes"], "frames": merge["frames"],
                 "train_episodes": len(merge["train_episodes"]), "held_out_episodes": len(merge["held_out_episodes"]),
                 "split_from": merge["split_from"], "merge": merge_summary},
        "settings": {k: config[k] for k in ("seed", "batch_size", "steps", "save_freq", "log_freq", "optimizer")},
    }
    (provenance / "training.json").write_text(json.dumps(training, indent=1) + "\n")
    curve = loss_curve(args.log.read_text(errors="replace"), config["log_freq"])
    (provenance / "train.jsonl").write_text("".join(json.dumps(row) + "\n" for row in curve))
    heldout = args.run / "heldout.jsonl"
    if heldout.is_file():
        shutil.copy(heldout, provenance / "heldout.jsonl")
    dev_runs = sorted(d for d in args.dev.iterdir() if d.is_dir()) if args.dev else []
    for run in dev_runs:
        (provenance / "dev" / run.name).mkdir(parents=True)
        for name in ("results.json", "table.md"):
            shutil.copy(run / name, provenance / "dev" / run.name / name)
    print(f"{args.out}: step {args.step}, {len(curve)} loss points, dev {[run.name for run in dev_runs]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
