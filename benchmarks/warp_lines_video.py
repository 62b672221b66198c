"""Benchmark: the line-preserving warp of a clip with its background plate (issue #26, video).

Prints one JSON object. Synthetic clips with a known background, tracked as a real clip
would be, at a slimming edit (-10 kg, -6 cm waist), for three ways of filling what the
slimmer person uncovers - the clip's background plate (``"plate"``, the default), the photo
path's inpainting frame by frame (``"inpainted"``) and the MLS ``affine`` warp, which moves
the background instead:

- fill: the mean absolute grey error against the true background where the slimmer person
  uncovers it, per frame (goal <= 3 with a static camera, <= 6 otherwise);
- flicker: between consecutive frames, where both show uncovered background, the mean grey
  change of the output beyond the true background's own change (a static background should
  stay static; under a pan, move as the scene does);
- lines (still camera): per frame the worst background segment's deviation from its straight
  line (px) up to 2 px from the edited person; the worst frame, the median frame, and the
  frames within the goal's 0.5 px;
- still: a still camera (the person walking in front of the room) and ``pan``: the camera
  panning 4 px a frame (the plate's measured shift against the true one);
- speed: per 1280x720 frame, the plate's pass over the clip (per frame) and the warp of one
  frame (plate lookup and agreement, line detection, mesh solve, remap, fill, compositing)
  against MLS's
  in the same run; goal <= 100 ms a frame on top of tracking.

    PYTHONPATH=src .venv/bin/python benchmarks/warp_lines_video.py [--frames 12] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

SLIM = {"weight": -10.0, "waist": -6.0}


def _clip_file(frames, directory: Path, name: str) -> Path:
    from vizcraft.video import write_video
    from vizcraft.video.io import VideoInfo

    h, w = frames[0].shape[:2]
    path = directory / name
    write_video(path, frames, VideoInfo(path, Fraction(12), w, h, len(frames), False, "video"))
    return path


def fill_figures(frames, masks, backgrounds, directory: Path, name: str, segments=None) -> dict:
    """Fill and flicker of the three fills on one clip (``backgrounds``: the true one per frame),
    and with ``segments`` (L, 4), the still background's true lines, their worst deviation (px)
    and slope change (degrees) over the frames up to 2 px from the edited person."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.video import warp_frame
    from vizcraft.reshape.plate import build_plate
    from vizcraft.reshape.track import track_video
    from vizcraft.reshape.warp_quality import fill_error, segment_straightness
    from vizcraft.video import FrameSource

    src = FrameSource(_clip_file(frames, directory, name))
    track = track_video(src, shape_frames=4)
    plate = build_plate(src, track)
    coefficients = edit_body(Body.from_pca(track.lam), SLIM).body.coefficients
    decoded = [f for _, f in src.frames()]
    out = {"frames": len(decoded), "tracked": int(np.sum(track.ok)), "camera": "still" if plate.still else "moving",
           "plate_known_share": round(float(plate.known.mean()), 3),
           "plate_shift_px": [round(float(m[0, 2] - plate.to_canvas[0][0, 2]), 2) for m in plate.to_canvas]}
    for kind in ("plate", "inpainted", "affine"):
        shown, errors, bends = {}, [], []
        for k in np.flatnonzero(track.ok):
            w = warp_frame(decoded[k], track.fit(k), track.mask(k), coefficients, "affine" if kind == "affine" else "lines",
                           True, plate.view(k) if kind == "plate" else None)
            person = cv2.remap(masks[k].astype(np.float32), *w.maps, cv2.INTER_LINEAR) > 0.5
            region = masks[k] & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
            errors.append(fill_error(w.image, backgrounds[k], region))
            shown[int(k)] = (w.image, region)
            if segments is not None:
                bends.append([r for r in segment_straightness(w.image, backgrounds[k], segments, person)
                              if r["deviation"] is not None])
        steps = []
        for k in shown:
            if k + 1 in shown:
                change = shown[k + 1][0].astype(int) - shown[k][0].astype(int)
                true_change = backgrounds[k + 1].astype(int) - backgrounds[k].astype(int)
                both = shown[k][1] & shown[k + 1][1]
                steps.append(float(np.abs(change - true_change).mean(-1)[both].mean()))
        out[kind] = {"fill_mae_grey_mean": round(float(np.mean(errors)), 2),
                     "fill_mae_grey_max": round(float(np.max(errors)), 2),
                     "flicker_grey": round(float(np.mean(steps)), 2)}
        if bends:
            worst = [max(r["deviation"] for r in frame) for frame in bends if frame]
            out[kind] |= {"line_deviation_max_px": round(max(worst), 3),
                          "line_deviation_median_frame_px": round(float(np.median(worst)), 3),
                          "frames_lines_within_0.5px": f"{sum(d <= 0.5 for d in worst)}/{len(worst)}",
                          "slope_change_max_deg": round(max(abs(r["slope_deg"]) for f in bends for r in f), 3)}
    return out


def speed_720p(n_frames: int, repeats: int, directory: Path) -> dict:
    """Per-frame time of the plate and of the warp at 1280x720 against MLS's."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.video import warp_frame
    from vizcraft.reshape.plate import build_plate
    from vizcraft.reshape.track import track_video
    from vizcraft.synthetic.humans import make_synthetic_clip
    from vizcraft.video import FrameSource

    clip = make_synthetic_clip(n_frames, 1280, 720)
    src = FrameSource(_clip_file(clip.frames, directory, "speed.mp4"))
    track = track_video(src, shape_frames=4)
    coefficients = edit_body(Body.from_pca(track.lam), SLIM).body.coefficients
    decoded = [f for _, f in src.frames()]
    plate_s = []
    for _ in range(repeats):
        t = time.perf_counter()
        plate = build_plate(src, track)
        plate_s.append(time.perf_counter() - t)
    ok = np.flatnonzero(track.ok)
    # the tracked fit and mask are the tracking's: evaluated before the clock starts
    fits = {k: (track.fit(k), track.mask(k)) for k in ok}

    def per_frame(kind):
        wall, cpu = [], []
        for _ in range(repeats):
            for k in ok:
                t, c = time.perf_counter(), time.process_time()
                warp_frame(decoded[k], *fits[k], coefficients, kind, True, plate.view(k) if kind == "lines" else None)
                wall.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
        return 1000 * statistics.median(wall), 1000 * statistics.median(cpu)

    lines_ms, lines_cpu = per_frame("lines")
    mls_ms, mls_cpu = per_frame("affine")
    plate_ms = 1000 * statistics.median(plate_s) / len(decoded)
    return {"size": "1280x720", "frames": len(decoded), "plate_ms_per_frame": round(plate_ms, 1),
            "lines_warp_ms": round(lines_ms, 1), "lines_total_ms_per_frame": round(plate_ms + lines_ms, 1),
            "mls_warp_ms": round(mls_ms, 1), "lines_over_mls": round(lines_ms / mls_ms, 2),
            "cpu_ms": {"lines": round(lines_cpu, 1), "mls": round(mls_cpu, 1)},
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def video_figures(frames: int = 12, repeats: int = 3, speed_only: bool = False) -> dict:
    """The whole benchmark as one dict (what ``main`` prints; ``warp_lines.py --video`` too)."""
    from vizcraft.synthetic.humans import make_panning_clip, make_synthetic_clip, room_background, room_lines

    result = {"edit": SLIM, "load_average_before": [round(x, 2) for x in os.getloadavg()],
              "goals": {"fill_mae_grey_still": 3, "fill_mae_grey": 6, "line_deviation_max_px": 0.5,
                        "ms_720p_on_top_of_tracking": 100}}
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        if not speed_only:
            still = make_synthetic_clip(frames, 480, 600)
            result["still"] = fill_figures(still.frames, still.masks, [room_background(480, 600, 0)] * frames,
                                           directory, "still.mp4", room_lines(480, 600))
            # the person steps 0.6 m over the clip whatever its length: they stay in the frame
            pan = make_panning_clip(frames, 480, 600, pan_px=4, step_m=0.6 / frames)
            result["pan"] = fill_figures(pan.frames, pan.masks, pan.backgrounds, directory, "pan.mp4")
            result["pan"]["true_shift_px"] = [4.0 * k for k in range(frames)]
        result["speed"] = speed_720p(frames, repeats, directory)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=12, help="frames per clip")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (median)")
    p.add_argument("--speed-only", action="store_true")
    args = p.parse_args()
    print(json.dumps(video_figures(args.frames, args.repeats, args.speed_only), indent=1))


if __name__ == "__main__":
    main()
