"""The reshape part of ``make demo``: a built-in synthetic photo made heavier, taller and
slimmer at the waist, written before/after side by side."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ..fileio import atomic_write_bytes
from ..render import save_png
from ..synthetic.humans import make_synthetic_clip, make_synthetic_photo
from ..video import FrameSource, write_video
from ..video.io import VideoInfo
from .photo import reshape_photo, write_debug
from .track import track_video
from .video import report_path, reshape_video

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


def run_video_demo(output, progress=None, n_frames: int = 12) -> dict:
    """Track and reshape a built-in synthetic clip; writes ``reshape_video_before_after.mp4``
    (input and result side by side), the reshaped clip and its report."""
    output = Path(output)
    clip = make_synthetic_clip(n_frames)
    h, w = clip.frames[0].shape[:2]
    src_path = output / "reshape_video_input.mp4"
    write_video(src_path, clip.frames, VideoInfo(src_path, Fraction(12), w, h, n_frames, False, "video"))
    src = FrameSource(src_path)
    track = track_video(src, output=output / "reshape_video.track.npz",
                        progress=(lambda d, n: progress(d, n, "video: tracking")) if progress else None)
    out = output / "reshape_video_output.mp4"
    reshape_video(src, track, {"weight": 12.0, "waist": -3.0}, out, locks=["height"],
                  progress=(lambda d, n: progress(d, n, "video: reshaping")) if progress else None)
    both = output / "reshape_video_before_after.mp4"
    pairs = (np.hstack([a, b]) for (_, a), (_, b) in zip(src.frames(), FrameSource(out).frames()))
    write_video(both, pairs, VideoInfo(both, Fraction(12), 2 * w, h, n_frames, False, "video"))
    return {"reshape_video_before_after": str(both), "reshape_video_output": str(out),
            "reshape_video_report": str(report_path(out))}
