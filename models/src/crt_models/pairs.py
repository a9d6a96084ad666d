"""`crt-make-pairs`: clean PNG frames -> a paired set (`ROOT/manifest.jsonl`, see `crt_models.data`).

    crt-make-pairs --frames runs/frames/metaworld --out models/data/metaworld-pairs
    crt-make-pairs --synthetic 64 --size 96 --engine python --out /tmp/pairs   # no simulator needed

`--engine crt-corrupt` (default) runs the Rust corruption engine, the one crt-node's input comes
from, once per (frame, corruption): `crt-corrupt --corruption SPEC IN.png OUT.png`.
`--engine python` uses `crt_models.synthetic` (a stand-in for tests and bootstrapping).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from .synthetic import PAPER_CORRUPTIONS, corrupt, scene


def _label_dir(spec: str) -> str:
    return spec.replace(":", "_").replace(",", "+").replace("@", "_s")


def find_crt_corrupt(explicit: str | None) -> str:
    if explicit:
        return explicit
    repo = Path(__file__).resolve().parents[3]
    for cand in (repo / "target/release/crt-corrupt", repo / "target/debug/crt-corrupt"):
        if cand.exists():
            return str(cand)
    found = shutil.which("crt-corrupt")
    if not found:
        raise SystemExit("crt-make-pairs: no crt-corrupt: `cargo build -p crt-corruption` or pass --crt-corrupt")
    return found


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crt-make-pairs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--frames", help="folder of clean PNG frames (searched recursively)")
    src.add_argument("--synthetic", type=int, metavar="N", help="make N procedural clean frames instead")
    ap.add_argument("--size", type=int, default=128, help="with --synthetic: frame size")
    ap.add_argument("--out", required=True)
    ap.add_argument("--corruptions", default=",".join(PAPER_CORRUPTIONS).replace(",", ";"),
                    help="';'-separated specs (default: the paper's five)")
    ap.add_argument("--engine", choices=["crt-corrupt", "python"], default="crt-corrupt")
    ap.add_argument("--crt-corrupt", default=None, help="path of the crt-corrupt binary")
    ap.add_argument("--limit", type=int, default=None, help="use at most this many clean frames")
    ap.add_argument("--stride", type=int, default=1, help="keep every k-th clean frame")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    out = Path(args.out)
    (out / "clean").mkdir(parents=True, exist_ok=True)
    specs = [s.strip() for s in args.corruptions.split(";") if s.strip()]
    rng = np.random.default_rng(args.seed)
    cleans: list[tuple[Path, str]] = []  # (file under out/clean, episode group)
    if args.synthetic:
        for i in range(args.synthetic):
            ep, step = i // 8, i % 8
            dst = out / "clean" / f"ep{ep:04d}" / f"{step:06d}.png"
            dst.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(scene(args.size, args.size, rng)).save(dst)
            cleans.append((dst, f"ep{ep:04d}"))
    else:
        root = Path(args.frames)
        files = sorted(root.rglob("*.png"))[:: args.stride][: args.limit]
        if not files:
            raise SystemExit(f"crt-make-pairs: no PNG frames under {root}")
        for f in files:
            rel = f.relative_to(root)
            dst = out / "clean" / rel
            _link_or_copy(f, dst)
            cleans.append((dst, str(rel.parent)))
    binary = find_crt_corrupt(args.crt_corrupt) if args.engine == "crt-corrupt" else None
    lines = []
    for spec in specs:
        for clean, group in cleans:
            rel = clean.relative_to(out / "clean")
            dst = out / _label_dir(spec) / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            if binary:
                subprocess.run([binary, "--corruption", spec, str(clean), str(dst)], check=True,
                               stdout=subprocess.DEVNULL)
            else:
                img = np.asarray(Image.open(clean).convert("RGB"))
                Image.fromarray(corrupt(img, spec, rng)).save(dst)
            lines.append(json.dumps({"clean": str(clean.relative_to(out)), "corrupted": str(dst.relative_to(out)),
                                     "corruption": spec, "episode": group, "engine": args.engine}))
    (out / "manifest.jsonl").write_text("\n".join(lines) + "\n")
    print(f"crt-make-pairs: {len(lines)} pairs ({len(cleans)} clean frames x {len(specs)} corruptions, "
          f"engine {args.engine}) -> {out}/manifest.jsonl")
    return 0


if __name__ == "__main__":
    sys.exit(main())
