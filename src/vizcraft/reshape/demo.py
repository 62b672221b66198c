"""The reshape part of ``make demo``: a built-in synthetic photo made heavier, taller and
slimmer at the waist, written before/after side by side."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..fileio import atomic_write_bytes
from ..render import save_png

DEMO_EDIT = {"weight": 10.0, "height": 5.0, "waist": -4.0}


def _label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    scale = image.shape[0] / 900
    cv2.rectangle(out, (0, 0), (image.shape[1], int(44 * scale)), (255, 255, 255), -1)
    cv2.putText(out, text, (int(10 * scale), int(31 * scale)), cv2.FONT_HERSHEY_SIMPLEX,
                0.8 * scale, (20, 20, 20), max(1, int(2 * scale)), cv2.LINE_AA)
    return out


def run_reshape_demo(output, progress=None) -> dict:
    """Writes ``reshape_input.png``, ``reshape_before_after.png`` and ``reshape_report.json``
    under ``output``; returns their paths."""
    from ..fixtures.humans import make_synthetic_photo
    from .photo import reshape_photo, write_debug

    output = Path(output)
    if progress:
        progress(0, 3, "reshape: building the body model (first run only)")
    photo = make_synthetic_photo()
    if progress:
        progress(1, 3, "reshape: fitting the synthetic photo")
    result = reshape_photo(photo.image, DEMO_EDIT)
    if progress:
        progress(2, 3, "reshape: writing before/after")
    r = result.edit
    before = _label(photo.image, f"before: {r.before['height']:.0f} cm, {r.before['weight']:.0f} kg, "
                                 f"waist {r.before['waist']:.0f} cm")
    after = _label(result.image, f"after: {r.after['height']:.0f} cm, {r.after['weight']:.0f} kg, "
                                 f"waist {r.after['waist']:.0f} cm")
    paths = {
        "reshape_input": save_png(output / "reshape_input.png", photo.image),
        "reshape_before_after": save_png(output / "reshape_before_after.png", np.hstack([before, after])),
    }
    write_debug(result, photo.image, output / "reshape_debug")
    report = output / "reshape_report.json"
    atomic_write_bytes(report, json.dumps(result.report(), indent=1).encode())
    paths["reshape_report"] = report
    if progress:
        progress(3, 3, "reshape: done")
    return {k: str(v) for k, v in paths.items()}
