"""Benchmark: line-preserving, layered photo warp (issue #26) against the MLS warp.

Prints one JSON object. On synthetic rooms with a known background and known lines (the room
with door frame, skirting board and shelf, and the same room with a tiled wall), fitted with
the detector as a real photo would be, at the demo edit (+10 kg, +5 cm, -4 cm waist) and a
slimming edit (-10 kg, -6 cm waist), for the "lines" warp and the MLS "affine" warp:

- lines: per background segment, the largest deviation (px) from its fitted straight line
  and the slope change (degrees), measured from the output image right up to 2 px from the
  edited person (``warp_quality.segment_straightness``); goals <= 0.5 px and <= 0.3 degrees;
- fill: the mean absolute grey-level error against the true background where the slimmer
  person uncovers it (``warp_quality.fill_error``); goal <= 6;
- closure: the share of the symmetric difference to the truly edited body's silhouette the
  warp closes (``warp_quality.warp_closure``); goal: no lower than MLS's;
- speed: the whole "lines" warp (line detection, solve, remap, fill) per 1920x1080 frame,
  median of ``--repeats``, beside the MLS warp's; goal <= 150 ms.

    PYTHONPATH=src .venv/bin/python benchmarks/warp_lines.py [--repeats 5] [--speed-only]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import cv2
import numpy as np

EDITS = {"demo": {"weight": 10.0, "height": 5.0, "waist": -4.0}, "slim": {"weight": -10.0, "waist": -6.0}}
KINDS = ("lines", "affine")


def scene_figures(tiles: bool, width: int = 640, height: int = 800) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.reshape.photo import warp_person
    from vizcraft.reshape.warp_quality import fill_error, segment_straightness, warp_closure
    from vizcraft.synthetic.humans import make_synthetic_photo, room_background, room_lines

    truth_bg = room_background(width, height, 0, tiles=tiles)
    photo = make_synthetic_photo(width=width, height=height, background=truth_bg)
    segments = room_lines(width, height, tiles=tiles)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    out = {}
    for name, edit in EDITS.items():
        fitted = edit_body(Body(fit.coefficients), edit).body.coefficients
        true_edit = edit_body(photo.body, edit).body
        row = {}
        for kind in KINDS:
            w = warp_person(photo.image, fit, fitted, obs.mask, kind)
            person = cv2.remap(photo.mask.astype(np.float32), *w.maps, cv2.INTER_LINEAR) > 0.5
            per_seg = [r for r in segment_straightness(w.image, truth_bg, segments, person) if r["deviation"] is not None]
            grown = cv2.dilate(person.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
            uncovered = photo.mask & ~grown
            row[kind] = {
                "line_deviation_max_px": round(max(r["deviation"] for r in per_seg), 3),
                "slope_change_max_deg": round(max(abs(r["slope_deg"]) for r in per_seg), 3),
                "segments": len(per_seg),
                "nearest_profile_px": round(min(r["nearest"] for r in per_seg), 2),
                "uncovered_px": int(uncovered.sum()),
                "uncovered_mae_grey": round(fill_error(w.image, truth_bg, uncovered), 2),
                "closure": round(warp_closure(photo.body, true_edit, photo.rotvecs, np.zeros(3), photo.camera,
                                              photo.image, photo.mask, fit, fitted, obs.mask, kind), 3),
            }
        out[name] = row
    return {"scene": "tiled wall" if tiles else "room", "size": f"{width}x{height}", "edits": out}


def time_1080p(repeats: int) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.reshape.photo import PreparedWarp
    from vizcraft.synthetic.humans import make_synthetic_photo

    photo = make_synthetic_photo(width=1920, height=1080)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    res, cpu = {}, {}
    for name, edit in EDITS.items():
        coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
        for kind in KINDS:
            prepared = PreparedWarp(fit, obs.mask, kind)        # the fitted person's controls, once
            t, c = [], []
            for _ in range(repeats + 1):            # the first is a warm-up
                t0, c0 = time.perf_counter(), time.process_time()
                prepared.warp(photo.image, coeffs)
                t.append(time.perf_counter() - t0)
                c.append(time.process_time() - c0)
            res[f"{name} {kind}"] = round(1000 * statistics.median(t[1:]), 1)
            cpu[f"{name} {kind}"] = round(1000 * statistics.median(c[1:]), 1)
    return {"size": "1920x1080", "ms_per_frame_median": res, "cpu_ms_per_frame_median": cpu,
            "load_average_1min": round(os.getloadavg()[0], 2),
            "note": "PreparedWarp.warp: the edited controls and the warp (lines: line detection, mesh solve, "
                    "inversion, remap, fill and compositing; affine: anchors' MLS map, remap). cpu: the "
                    "process's CPU time over all its threads, which other jobs' load inflates less than the "
                    "wall time"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--speed-only", action="store_true", help="only the 1080p timings")
    args = ap.parse_args()
    if args.speed_only:
        print(json.dumps({"benchmark": "warp_lines", "speed": time_1080p(args.repeats)}, indent=1))
        return
    result = {"benchmark": "warp_lines", "machine": "2-core CPU, no GPU",
              "goals": {"line_deviation_max_px": 0.5, "slope_change_max_deg": 0.3, "uncovered_mae_grey": 6,
                        "closure": "no lower than affine", "ms_1080p": 150},
              "scenes": [scene_figures(False), scene_figures(True)],
              "speed": time_1080p(args.repeats)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
