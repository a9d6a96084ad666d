"""The corruption gallery's two Python steps; `scripts/make-gallery.sh` runs them around `crt-corrupt`.

    gallery.py frames OUT_DIR          # one clean Meta-World (corner2, 480²) and LIBERO-10 (agentview, 360²) frame
    gallery.py sheet CORRUPTED_DIR OUT.png --clean FRAME.png --specs SPECS --title TITLE [--thumb N] [--tile N]
                                       # N-px thumbnails (thumbs/<OUT's name>/) and one labelled contact sheet
    gallery.py readme OUT_DIR --specs SPECS
                                       # OUT_DIR/README.md showing the sheets and every thumbnail

The frames come from the simulators in sim-bridge (seed 0, episode 0, a few zero-action steps so
LIBERO's objects have settled). Every corruption is applied at the frame's own resolution, the way
the pipeline applies it; only then is the result shrunk (area filter) to a thumbnail, so what the
gallery shows is how the full frame looks when viewed small.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

METAWORLD = ("metaworld/drawer-open-v3", "corner2", 480)
LIBERO = ("libero_10/0", "agentview", 360)
SETTLE_STEPS = 10


def render_frames(out_dir: Path) -> None:
    from crt_bridge.sim import make_simulator

    out_dir.mkdir(parents=True, exist_ok=True)
    for name, (task, camera, side) in {"metaworld": METAWORLD, "libero": LIBERO}.items():
        sim = make_simulator(task, seed=0, width=side, height=side, cameras=[camera])
        try:
            obs = sim.reset(0)
            for _ in range(SETTLE_STEPS):
                obs = sim.step(np.zeros(sim.action_dim))
            image = obs.images[camera]
        finally:
            sim.close()
        path = out_dir / f"{name}.png"
        Image.fromarray(np.ascontiguousarray(image)).save(path, optimize=True)
        print(f"gallery: {task} {camera} {image.shape[1]}x{image.shape[0]} -> {path}")


def file_name(spec: str) -> str:
    """`gaussian-noise:0.2` -> `gaussian-noise_0.2`, `motion-blur@3` -> `motion-blur@3`."""
    return spec.replace(":", "_").replace(",", "+")


def thumbnail(path: Path, tile: int) -> Image.Image:
    image = Image.open(path).convert("RGB")
    return image.resize((tile, tile), Image.Resampling.BOX)


def font(size: int) -> ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has only the bitmap font
        return ImageFont.load_default()


def build_sheet(corrupted: Path, out: Path, clean: Path, specs: list[str], title: str, thumb: int, tile: int) -> None:
    """One row per corruption (the paper's five first), one column per severity."""
    thumbs = out.parent / "thumbs" / out.stem
    thumbs.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, list[tuple[str, str]]]] = [("clean", [("clean", "")])]
    for spec in specs:
        name, at, level = spec.partition("@")
        if at:
            if not rows or rows[-1][0] != name:
                rows.append((name, []))
            rows[-1][1].append((spec, f"@{level}"))
        else:
            rows.append((spec, [(spec, "")]))

    label_w, gap, caption = 170, 4, 16
    columns = max(len(cells) for _, cells in rows)
    head = 34
    width = label_w + columns * (tile + gap)
    height = head + len(rows) * (tile + caption + gap)
    sheet = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((8, 8), title, fill="black", font=font(18))
    small, label = font(12), font(14)
    for r, (name, cells) in enumerate(rows):
        y = head + r * (tile + caption + gap)
        draw.text((8, y + tile // 2 - 8), name, fill="black", font=label)
        for c, (spec, severity) in enumerate(cells):
            source = clean if spec == "clean" else corrupted / f"{file_name(spec)}.png"
            if spec != "clean":
                thumbnail(source, thumb).save(thumbs / f"{file_name(spec)}.png", optimize=True)
            x = label_w + c * (tile + gap)
            sheet.paste(thumbnail(source, tile), (x, y))
            if severity:
                draw.text((x + 2, y + tile + 1), severity, fill="black", font=small)
    sheet.save(out, optimize=True)
    print(f"gallery: {len(specs)} corruptions, {math.ceil(out.stat().st_size / 1024)} KiB -> {out}")


def group(specs: list[str]) -> list[tuple[str, list[str]]]:
    """Specs by corruption name, in order: `[("motion-blur", ["motion-blur@1", ...]), ...]`."""
    groups: list[tuple[str, list[str]]] = []
    for spec in specs:
        name = spec.partition("@")[0] if "@" in spec else spec
        if groups and groups[-1][0] == name:
            groups[-1][1].append(spec)
        else:
            groups.append((name, [spec]))
    return groups


README = """# Corruption gallery

Every corruption of `crt-corrupt --list-specs` (the paper's five at its parameters, the extended
set at severities 1-5) on one clean Meta-World frame (drawer-open-v3, camera `corner2`, 480x480)
and one LIBERO-10 frame (task 0, `agentview`, 360x360), both rendered by the simulators in
[`sim-bridge`](../../sim-bridge/README.md) (seed 0, episode 0, after {settle} zero-action steps).

Regenerate everything here with

```sh
scripts/make-gallery.sh              # renders the two frames first (LIBERO loads in ~40 s)
scripts/make-gallery.sh --no-render  # reuses frames/*.png
```

Each frame is corrupted by `crt-corrupt` at its full resolution with seed 0, episode 0, step 0
and its camera's name, exactly the draws corrupt-node makes for that frame on the bus, and only
then shrunk (area average) to a thumbnail. Shrinking hides single-pixel detail: dead pixels and
the finer noise are much plainer at full resolution
(`target/release/crt-corrupt --corruption dead-pixels@5 --camera corner2 docs/gallery/frames/metaworld.png out.png`
from the repository root gives the gallery's frame at 480x480).
`frame-freeze` is not shown: on a single frame it repeats nothing, so the frame looks clean.

Contents: [`frames/`](frames) the two clean full-resolution inputs; [`metaworld.png`](metaworld.png)
and [`libero.png`](libero.png) the contact sheets (96 px tiles); [`thumbs/`](thumbs) one
{thumb} px PNG per corruption and setting (`thumbs/<benchmark>/<spec>.png`, `:` written `_`).

## Meta-World

![Meta-World contact sheet](metaworld.png)

## LIBERO-10

![LIBERO-10 contact sheet](libero.png)

## Every thumbnail

{tables}
"""


def write_readme(out_dir: Path, specs: list[str], thumb: int) -> None:
    groups = group(specs)
    columns = max(len(members) for _, members in groups)
    tables = []
    for bench, title in (("metaworld", "Meta-World"), ("libero", "LIBERO-10")):
        lines = [
            f"### {title}",
            "",
            "| corruption | " + " | ".join(["default or @1"] + [f"@{i + 1}" for i in range(1, columns)]) + " |",
        ]
        lines.append("|---" * (columns + 1) + "|")
        for name, members in groups:
            cells = [
                f'<img src="thumbs/{bench}/{file_name(spec)}.png" width="{thumb}" alt="{spec}">' for spec in members
            ]
            label = members[0] if len(members) == 1 else name
            lines.append(f"| `{label}` | " + " | ".join(cells + [""] * (columns - len(cells))) + " |")
        tables.append("\n".join(lines))
    text = README.format(settle=SETTLE_STEPS, thumb=thumb, tables="\n\n".join(tables))
    (out_dir / "README.md").write_text(text)
    print(f"gallery: {out_dir / 'README.md'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    frames = commands.add_parser("frames", help="render the two clean frames")
    frames.add_argument("out_dir", type=Path)
    sheet = commands.add_parser("sheet", help="thumbnails and a contact sheet of corrupted frames")
    sheet.add_argument("corrupted", type=Path, help="folder of SPEC.png written by make-gallery.sh")
    sheet.add_argument("out", type=Path)
    sheet.add_argument("--clean", type=Path, required=True)
    sheet.add_argument("--specs", type=Path, required=True, help="file of specs, one a line")
    sheet.add_argument("--title", required=True)
    sheet.add_argument("--thumb", type=int, default=120, help="side of the individual thumbnails")
    sheet.add_argument("--tile", type=int, default=96, help="side of the contact sheet's tiles")
    readme = commands.add_parser("readme", help="write OUT_DIR/README.md")
    readme.add_argument("out_dir", type=Path)
    readme.add_argument("--specs", type=Path, required=True)
    readme.add_argument("--thumb", type=int, default=120)
    args = parser.parse_args()
    if args.command == "frames":
        render_frames(args.out_dir)
        return
    specs = [line.strip() for line in args.specs.read_text().splitlines() if line.strip()]
    if args.command == "readme":
        write_readme(args.out_dir, specs, args.thumb)
    else:
        build_sheet(args.corrupted, args.out, args.clean, specs, args.title, args.thumb, args.tile)


if __name__ == "__main__":
    main()
