"""Image utilities around the renderer: atomic PNG writing, contact sheets, distinct colours."""

from __future__ import annotations

import colorsys
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..fileio import atomic_path

__all__ = ["save_png", "contact_sheet", "distinct_colors", "to_uint8_rgb"]


def to_uint8_rgb(image: np.ndarray) -> np.ndarray:
    """Convert an image to ``(H, W, 3) uint8`` RGB.

    Accepts ``(H, W)`` grey, ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)`` (alpha composited over
    white); integer input is read as 0-255, float input as [0, 1].
    """
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"expected an (H, W), (H, W, 1|3|4) image; got shape {a.shape}")
    if a.dtype == np.uint8:
        f = None
    elif a.dtype.kind in "ui" or a.dtype == np.bool_:
        f = np.clip(a.astype(np.float64), 0, 255) / 255.0 if a.dtype != np.bool_ else a * 1.0
    else:
        f = np.clip(np.nan_to_num(a.astype(np.float64)), 0.0, 1.0)
    if f is None:
        if a.shape[2] == 3:
            return np.ascontiguousarray(a)
        f = a.astype(np.float64) / 255.0
    if f.shape[2] == 1:
        f = np.repeat(f, 3, axis=2)
    elif f.shape[2] == 4:
        alpha = f[:, :, 3:4]
        f = f[:, :, :3] * alpha + (1.0 - alpha)
    return np.ascontiguousarray(np.round(f * 255.0).astype(np.uint8))


def save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write ``image`` as a PNG, atomically.

    The image is written to a temporary file in the destination folder and moved into place
    with :func:`os.replace`, so readers never see a partial file. Parent folders are created.

    Parameters
    ----------
    path : str or PathLike
        Destination file.
    image : (H, W, 3) or (H, W, 4) uint8 (or float in [0, 1], or (H, W) grey)
        RGBA input keeps its alpha channel in the file.

    Returns
    -------
    Path
        The destination path.
    """
    path = Path(path)
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 4:
        if a.dtype != np.uint8:
            a = np.round(np.clip(np.nan_to_num(a.astype(np.float64)), 0, 1) * 255).astype(np.uint8)
        pil = Image.fromarray(np.ascontiguousarray(a), mode="RGBA")
    else:
        pil = Image.fromarray(to_uint8_rgb(a), mode="RGB")
    with atomic_path(path) as tmp:
        pil.save(tmp, format="PNG")
    return path


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 or no FreeType: fixed bitmap font
        return ImageFont.load_default()


def _fit_text(draw: ImageDraw.ImageDraw, text: str, font, max_width: int) -> str:
    if draw.textlength(text, font=font) <= max_width:
        return text
    ell = "..."
    lo, hi = 0, len(text)
    while lo < hi:  # longest prefix that fits with the ellipsis
        mid = (lo + hi + 1) // 2
        if draw.textlength(text[:mid] + ell, font=font) <= max_width:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + ell


def contact_sheet(
    images: Sequence[np.ndarray],
    labels: Sequence[str] | None = None,
    columns: int | None = None,
    cell: int | None = None,
    title: str | None = None,
    pad: int = 8,
) -> np.ndarray:
    """Lay images out in a grid, each with its label underneath, on white.

    Parameters
    ----------
    images : sequence of (H, W, 3|4) or (H, W) arrays
        At least one. Each is resized (aspect preserved) to fit a ``cell`` x ``cell`` square
        and centred in it.
    labels : sequence of str, optional
        One per image, drawn centred under it (truncated with "..." if too wide).
    columns : int, optional
        Default ``ceil(sqrt(len(images)))``.
    cell : int, optional
        Cell side in pixels; default the largest side among the images.
    title : str, optional
        Drawn across the top.
    pad : int
        Gap in pixels between cells and around the border.

    Returns
    -------
    (H, W, 3) uint8
        ``W = columns * cell + (columns + 1) * pad`` and
        ``H = title_h + rows * (cell + label_h) + (rows + 1) * pad``, where ``label_h`` is 0
        without labels and ``title_h`` is 0 without a title.
    """
    imgs = [to_uint8_rgb(im) for im in images]
    n = len(imgs)
    if n == 0:
        raise ValueError("contact_sheet: got no images")
    if labels is not None:
        labels = [str(s) for s in labels]
        if len(labels) != n:
            raise ValueError(f"contact_sheet: {n} images but {len(labels)} labels")
    columns = int(columns) if columns else int(math.ceil(math.sqrt(n)))
    if columns <= 0:
        raise ValueError("contact_sheet: columns must be positive")
    columns = min(columns, n)
    rows = int(math.ceil(n / columns))
    cell = int(cell) if cell else max(max(im.shape[0], im.shape[1]) for im in imgs)
    if cell <= 0:
        raise ValueError("contact_sheet: cell must be positive")
    pad = max(0, int(pad))

    label_font = _font(max(10, min(24, cell // 16)))
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    label_h = 0
    if labels is not None and any(labels):
        asc, desc = label_font.getmetrics()
        label_h = asc + desc + max(2, pad // 2)
    title_font = _font(max(12, min(36, int(cell * columns // 30))))
    title_h = 0
    if title:
        asc, desc = title_font.getmetrics()
        title_h = asc + desc + pad

    width = columns * cell + (columns + 1) * pad
    height = title_h + rows * (cell + label_h) + (rows + 1) * pad
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)

    if title:
        text = _fit_text(probe, title, title_font, width - 2 * pad)
        tw = draw.textlength(text, font=title_font)
        draw.text(((width - tw) / 2, pad), text, fill=(0, 0, 0), font=title_font)

    for i, im in enumerate(imgs):
        r, c = divmod(i, columns)
        x0 = pad + c * (cell + pad)
        y0 = title_h + pad + r * (cell + label_h + pad)
        h, w = im.shape[:2]
        s = cell / max(h, w)
        nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
        pil = Image.fromarray(im)
        if (nw, nh) != (w, h):
            pil = pil.resize((nw, nh), Image.Resampling.LANCZOS)
        sheet.paste(pil, (x0 + (cell - nw) // 2, y0 + (cell - nh) // 2))
        if pad >= 2:  # faint frame so cells on a white background stay apart
            draw.rectangle((x0 - 1, y0 - 1, x0 + cell, y0 + cell), outline=(228, 228, 228))
        if label_h and labels[i]:
            text = _fit_text(probe, labels[i], label_font, cell)
            tw = draw.textlength(text, font=label_font)
            draw.text((x0 + (cell - tw) / 2, y0 + cell + max(1, pad // 4)), text,
                      fill=(20, 20, 20), font=label_font)
    return np.asarray(sheet, dtype=np.uint8).copy()


def distinct_colors(n: int, seed: int = 0) -> np.ndarray:
    """``n`` well-separated, deterministic colours.

    Hues step by the golden ratio conjugate (so any prefix is spread around the wheel);
    saturation and value cycle through a few levels so that large ``n`` stays distinguishable.
    ``seed`` rotates the starting hue.

    Returns
    -------
    (n, 4) float
        RGBA in [0, 1], alpha 1. The RGB values are *linear* (sRGB-decoded), ready for
        :class:`~vizcraft.render.RenderMesh` colours, so they display as the intended hues after
        the renderer's gamma encoding. Apply ``c ** (1 / 2.2)`` for display-space values.
    """
    n = int(n)
    if n < 0:
        raise ValueError("distinct_colors: n must be >= 0")
    phi = 0.618033988749895
    h0 = (0.08 + seed * 0.7548776662466927) % 1.0
    sats = (0.72, 0.55, 0.88)
    vals = (0.92, 0.74, 0.58)
    out = np.ones((n, 4), dtype=np.float64)
    for i in range(n):
        h = (h0 + i * phi) % 1.0
        s = sats[i % 3]
        v = vals[(i // 3) % 3]
        out[i, :3] = colorsys.hsv_to_rgb(h, s, v)
    c = out[:, :3]
    out[:, :3] = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return out
