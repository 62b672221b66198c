"""Render the before/after pictures of README.md and docs/ from the built-in demo data.

Usage::

    PYTHONPATH=src python scripts/docs_images.py [--demo-output DIR] [--images docs/images]

Runs the built-in demo (procedural corpus, synthetic photo, procedural car, synthetic
annotated people; the video part is left out) into ``--demo-output`` (a temporary folder by
default; an existing demo output is reused, as ``vizcraft demo`` reuses its corpus), then
writes one picture per tool into ``--images``, scaled to at most ``MAX_WIDTH`` pixels wide
and refused if over ``MAX_BYTES``, so the repository stays small.
"""

from __future__ import annotations

import argparse
import io
import tempfile
from pathlib import Path

from PIL import Image
from tqdm import tqdm

from vizcraft.demo import run_demo
from vizcraft.fileio import atomic_write_bytes

MAX_BYTES = 300_000
MAX_WIDTH = 1400

# (picture in docs/images, demo outputs it is made of side by side, width)
PICTURES = (
    ("reshape_before_after.jpg", ("reshape_before_after.png",), 1000),
    ("blend_sequence.png", ("blend_sequence.png",), 1200),
    ("materials_before_after.png", ("materials/materials_before.png", "materials/materials_after.png"), 800),
    ("augment_contact_sheet.jpg", ("augment/contact_sheet.png",), 1200),
    ("hierarchy_levels.jpg", ("hierarchy_levels.png",), 1200),
)


def _side_by_side(paths: list[Path]) -> Image.Image:
    """The images at ``paths`` in one row, on white, each scaled to the tallest one's height."""
    images = [Image.open(p).convert("RGB") for p in paths]
    height = max(im.height for im in images)
    images = [im.resize((round(im.width * height / im.height), height)) if im.height != height else im
              for im in images]
    row = Image.new("RGB", (sum(im.width for im in images), height), "white")
    x = 0
    for im in images:
        row.paste(im, (x, 0))
        x += im.width
    return row


def encode(image: Image.Image, name: str, width: int) -> bytes:
    """``image`` scaled down to ``width`` pixels (never up), encoded by ``name``'s suffix."""
    width = min(width, MAX_WIDTH)
    if image.width > width:
        image = image.resize((width, round(image.height * width / image.width)), Image.LANCZOS)
    buf = io.BytesIO()
    if name.endswith(".jpg"):
        image.save(buf, "JPEG", quality=85, optimize=True)
    else:
        # a 256-colour palette: the renders are flat-shaded, so this loses nothing visible
        image.quantize(256, method=Image.MEDIANCUT, dither=Image.NONE).save(buf, "PNG", optimize=True)
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demo-output", type=Path, default=None, help="Folder for the demo's results (default: a temporary one).")
    ap.add_argument("--images", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        demo_dir = args.demo_output or Path(tmp)
        with tqdm(desc="demo", unit="step") as bar:
            def progress(done, total, what):
                bar.total = total
                bar.n = done
                bar.set_description(what[:40])
                bar.refresh()
            run_demo(demo_dir, progress=progress, tools=("blend", "reshape", "materials", "augment"))
        args.images.mkdir(parents=True, exist_ok=True)
        for name, sources, width in PICTURES:
            data = encode(_side_by_side([demo_dir / s for s in sources]), name, width)
            if len(data) > MAX_BYTES:
                raise SystemExit(f"{args.images / name}: {len(data)} bytes, over the {MAX_BYTES} allowed; "
                                 "lower its width in PICTURES")
            atomic_write_bytes(args.images / name, data)
            print(f"{args.images / name}: {Image.open(io.BytesIO(data)).size[0]} px wide, {len(data) // 1000} KB")


if __name__ == "__main__":
    main()
