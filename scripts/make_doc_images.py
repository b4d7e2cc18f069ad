"""Write the README's pictures (docs/img/*.png) from the demo's renders, so they can be remade.

    python3.11 scripts/dev.py demo --size 320 --samples 16 --scenes defaults,bell,fig8,fig10,doll,directed
    .venv-bpy53/bin/python scripts/make_doc_images.py [--renders out/paper/renders] [--out docs/img]
                                                      [--panel out/real_blender/d_panel.png]
                                                      [--install-from-disk out/real_blender/i_install_from_disk.png]
                                                      [--window-only]

Two pictures come from the real-window check instead (`python3 scripts/real_blender --only a,d,i`, or
`scripts/dev.py test --real-blender`): docs/img/panel.png (check d: the sidebar of Debian's Blender after a
job, cropped to the UI region) and docs/img/install_from_disk.png (check i: the Preferences window on Get
Extensions with its drop-down open and Install from Disk highlighted). Each is written only when its
screenshot exists; `--window-only` writes just these two, without the demo's renders.

Any Python with Pillow runs it (no Blender). The committed pictures come from exactly that demo run
(320-px renders, 16 Cycles samples: the full demo's 480 px / 24 samples take twice as long and are
downscaled to the same tiles anyway). Each picture is a contact sheet of downscaled renders with a label
under each (ASCII and ±: Pillow's default font has no ×), reduced to 256 colours, and must stay under
300 KB (it stops with an error otherwise).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parent.parent
LIMIT = 300 * 1024
BACKGROUND = (24, 24, 27)
TEXT = (225, 225, 225)

# name: (tile px, columns, [(render, label)])
SHEETS = {
    "before_after": (300, 2, [("doll", "before: the doll, voxelised"),
                              ("doll_weathered", "after: weathered 3x, radius 4")]),
    "opening_vs_weathering": (220, 3, [("bell", "the bell (Fig. 7c)"), ("opening", "opening, radius 6 (8a)"),
                                       ("weathering", "weathering, radius 6 ± 2 (8b)")]),
    "bell_sequence": (160, 6, [("bell", "original"), ("iteration_1", "1x"), ("iteration_2", "2x"),
                               ("iteration_3", "3x"), ("iteration_4", "4x"), ("iteration_5", "5x")]),
    "directable": (200, 3, [("directed_rain_none", "no exposure"), ("directed_rain", "rain from above"),
                            ("directed_tafoni", "tafoni (cavernous)"),
                            ("directed_rain_none_below", "no exposure, below"),
                            ("directed_rain_below", "rain, from below"),
                            ("directed_painted", "mask: the left half painted")]),
}


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType's sized default font
        return ImageFont.load_default()


def sheet(renders: Path, tile: int, columns: int, cells) -> Image.Image:
    missing = [name for name, _ in cells if not (renders / f"{name}.png").is_file()]
    if missing:
        raise SystemExit(f"make_doc_images: error: {renders}: no {', '.join(m + '.png' for m in missing)} "
                         "(run the demo with those scenes first, see --help)")
    font = _font(max(11, tile // 14))
    label_h, gap = font.size + 8 if hasattr(font, "size") else 20, 4
    rows = -(-len(cells) // columns)
    out = Image.new("RGB", (columns * tile + (columns + 1) * gap, rows * (tile + label_h) + (rows + 1) * gap),
                    BACKGROUND)
    draw = ImageDraw.Draw(out)
    for k, (name, label) in enumerate(cells):
        x = gap + (k % columns) * (tile + gap)
        y = gap + (k // columns) * (tile + label_h + gap)
        with Image.open(renders / f"{name}.png") as picture:
            out.paste(picture.convert("RGB").resize((tile, tile), Image.Resampling.LANCZOS), (x, y))
        width = draw.textlength(label, font=font)
        draw.text((x + (tile - width) / 2, y + tile + 3), label, fill=TEXT, font=font)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renders", type=Path, default=ROOT / "out" / "paper" / "renders",
                        help="the demo's renders (default out/paper/renders)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img", help="default docs/img")
    parser.add_argument("--panel", type=Path, default=ROOT / "out" / "real_blender" / "d_panel.png",
                        help="the real-window check's sidebar screenshot (default out/real_blender/d_panel.png)")
    parser.add_argument("--install-from-disk", type=Path,
                        default=ROOT / "out" / "real_blender" / "i_install_from_disk.png",
                        help="the real-window check's Preferences screenshot "
                             "(default out/real_blender/i_install_from_disk.png)")
    parser.add_argument("--window-only", action="store_true",
                        help="only the real-window check's pictures (no demo renders needed)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    dithered = Image.Dither.FLOYDSTEINBERG  # renders: smooth shading; the UI's flat colours need none
    written = [] if args.window_only else [(f"{name}.png", sheet(args.renders, tile, columns, cells), dithered)
                                           for name, (tile, columns, cells) in SHEETS.items()]
    # Blender's UI at 1:1 reads well; only a picture wider than this is scaled down.
    for filename, shot_path, widest in (("panel.png", args.panel, 360),
                                        ("install_from_disk.png", args.install_from_disk, 720)):
        if not shot_path.is_file():
            print(f"make_doc_images: no {shot_path} (the real-window check makes it): {filename} left as it is")
            continue
        with Image.open(shot_path) as shot:
            picture = shot.convert("RGB")
        if picture.width > widest:
            picture = picture.resize((widest, round(picture.height * widest / picture.width)),
                                     Image.Resampling.LANCZOS)
        written.append((filename, picture, Image.Dither.NONE))
    for filename, picture, dither in written:
        path = args.out / filename
        picture.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=dither) \
            .save(path, optimize=True)
        size = path.stat().st_size
        if size > LIMIT:
            raise SystemExit(f"make_doc_images: error: {path} is {size // 1024} KB, over {LIMIT // 1024} KB")
        print(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {picture.width}×{picture.height}, "
              f"{size // 1024} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
