"""Benchmark: photo reshaping - warp time per frame, fit time per photo, edit accuracy.

Prints one JSON object. Goals (issue #5, spec reshape.md) on this 2-core CPU machine:
warping <= 20 ms per frame at 720x576 and <= 60 ms at 1920x1080 (thesis: ~20 ms on a GPU);
edits land within 1 cm / 1 kg with locked attributes drifting <= 1 cm / 1 kg, the edited
bodies within 3 population standard deviations.

The warp is timed as a video frame would be: the controls (fixed per-part set plus outline
vertices of the fitted body, projected) are given; the timing covers the frame's background
anchors and falloff (from its mask), the backward map on the coarse grid, its interpolation
and cv2.remap.

    .venv/bin/python benchmarks/reshape_photo.py [--bodies 100] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def time_warp(width: int, height: int, repeats: int) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.body.fit import fit_person
    from vizcraft.synthetic.humans import make_synthetic_photo
    from vizcraft.reshape.photo import (DISTANCE_REACH, apply_warp, background_anchors, background_falloff,
                                        outside_distance, warp_controls)

    # a person filling ~80 % of the frame height, as in the thesis's footage
    photo = make_synthetic_photo(width=width, height=height, distance=14.0)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    edited = edit_body(Body(fit.coefficients), {"weight": 8.0, "waist": -4.0})
    src, dst = warp_controls(fit, edited.body.coefficients, mask=obs.mask)
    anchors = background_anchors(obs.mask, fit.height_px)

    def frame(kind):
        dist = outside_distance(obs.mask, DISTANCE_REACH * fit.height_px)     # as PreparedWarp
        a = background_anchors(obs.mask, fit.height_px, dist=dist)
        fall = background_falloff(obs.mask, fit.height_px, dist=dist)
        return apply_warp(photo.image, src, dst, kind, a, falloff=fall)

    frame("affine")   # warm-up
    times = {}
    for kind in ("affine", "similarity", "rigid"):
        t = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            frame(kind)
            t.append(time.perf_counter() - t0)
        times[kind] = round(1000 * statistics.median(t), 2)
    return {"size": f"{width}x{height}", "controls": int(len(src)), "anchors": int(len(anchors)),
            "ms_per_frame_median": times}


def fit_times(n: int) -> dict:
    from vizcraft.body.detect import detect_person
    from vizcraft.body.fit import fit_person
    from vizcraft.synthetic.humans import make_synthetic_photo

    t_det, t_fit, ious = [], [], []
    for variant in range(n):
        photo = make_synthetic_photo(pose_variant=variant % 4)
        t0 = time.perf_counter()
        obs = detect_person(photo.image)
        t_det.append(time.perf_counter() - t0)
        fit = fit_person(obs)
        t_fit.append(fit.seconds)
        sil = fit.silhouette()
        ious.append(float((sil & photo.mask).sum() / (sil | photo.mask).sum()))
    return {"photos": n, "size": "640x800", "detect_s_median": round(statistics.median(t_det), 3),
            "fit_s_median": round(statistics.median(t_fit), 2),
            "silhouette_iou": [round(i, 3) for i in ious]}


def edit_accuracy(n_bodies: int) -> dict:
    from vizcraft.body.edit import SUGGESTED_LOCKS, Body, edit_body
    from vizcraft.body.model import body_model
    from vizcraft.body.shape_space import sample_population, shape_space

    sp, bm = shape_space(), body_model()
    phen, local = sample_population(n_bodies, seed=12345)    # not the shape space's own sample
    edits = {"weight": 10.0, "height": 5.0, "waist": -4.0}
    stats = {}
    for attr, offset in edits.items():
        err, drift, sig, secs, starts = [], [], [], [], []
        for i in range(n_bodies):
            b = Body(bm.coefficients(phen[i:i + 1], local[i:i + 1])[0].numpy(), float(phen[i, 2]) * 100)
            starts.append(float(sp.sigma_distance(b.pca())[0]))
            t0 = time.perf_counter()
            r = edit_body(b, {attr: offset}, locks=SUGGESTED_LOCKS[attr])
            secs.append(time.perf_counter() - t0)
            err.append(abs(r.after[attr] - r.before[attr] - offset))
            drift.append(max(abs(r.after[lk] - r.before[lk]) for lk in SUGGESTED_LOCKS[attr]))
            sig.append(r.sigma)
        within = [s for s, s0 in zip(sig, starts) if s0 <= 3.0]
        stats[f"{attr} {offset:+g}"] = {
            "locks": list(SUGGESTED_LOCKS[attr]),
            "abs_error_mean": round(float(np.mean(err)), 3), "abs_error_max": round(float(np.max(err)), 3),
            "within_1_share": round(float(np.mean(np.array(err) <= 1.0)), 3),
            "locked_drift_max": round(float(np.max(drift)), 3),
            "sigma_max_for_bodies_starting_within_3": round(float(max(within)), 2) if within else None,
            "edited_within_3_sigma_share": round(float(np.mean(np.array(within) <= 3.0)), 3) if within else None,
            "seconds_median": round(statistics.median(secs), 3),
        }
    return {"bodies": n_bodies, "edits": stats,
            "pca_variance_20": round(float(sp.explained.sum()), 4),
            "pca_variance_first": round(float(sp.explained[0]), 4)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bodies", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--fits", type=int, default=4)
    args = ap.parse_args()
    result = {"benchmark": "reshape_photo", "machine": "2-core CPU, no GPU",
              "goals": {"warp_720x576_ms": 20, "warp_1920x1080_ms": 60, "edit_error": 1.0,
                        "locked_drift": 1.0, "sigma": 3.0}}
    result["warp"] = [time_warp(720, 576, args.repeats), time_warp(1920, 1080, args.repeats)]
    result["fit"] = fit_times(args.fits)
    result["edit"] = edit_accuracy(args.bodies)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
