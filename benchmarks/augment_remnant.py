"""Benchmark: what augment leaves where a moved limb was (issue #26).

Rendered people (``make_synthetic_photo``) in rooms whose people-free image is known
(``room_background``: door frame, shelf with books, skirting board, floor boards; every other
person on a tiled wall), annotated with their true joints. Each person is prepared once and
varied with seeded pose changes from the built-in pose database (pose only, and pose with a
1.5 sd shape change). Over the pixels of the original person (the true mask grown by 1 px, its
anti-aliased rim) that the new person leaves uncovered (the emitted mask grown by 2 px left
out), the absolute grey error of the sample against the true background: max, 99th
percentile, mean, and the share of pixels above 20 grey levels. The same people and
variations with the background filled by plain Telea (the fill augment had before) beside
the line-aware fill (``AugmentSettings.background_fill``), with the same hole.

    PYTHONPATH=src .venv/bin/python benchmarks/augment_remnant.py [--people 6] [--samples 3]
        [--masks true|grabcut] [--image contact.png]

Prints one JSON object (progress on stderr); ``--image`` writes a contact image: per row one
sample's vacated region, old fill | new fill | truth | the new fill's error (x4).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import cv2
import numpy as np
from tqdm import tqdm

from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import (
    AugmentSettings,
    SkipPerson,
    background_hole,
    choose_variation,
    fill_hole,
    prepare_person,
    synthesize,
)
from vizcraft.body.edit import Body
from vizcraft.render.sheet import save_png
from vizcraft.synthetic.humans import make_synthetic_photo, random_adult_phenotypes, room_background

ANNOTATED = np.r_[np.ones(17), np.zeros(6)]        # COCO joints annotated, the feet points not
GREY_LIMIT = 20.0


def grey(image: np.ndarray) -> np.ndarray:
    """(H, W) float grey levels (0-255) of an RGB image."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float64)


def vacated_region(original_mask: np.ndarray, new_mask: np.ndarray, rim_px: int = 2) -> np.ndarray:
    """(H, W) bool: the original person (grown by 1 px, its anti-aliased rim) minus the new
    person grown by ``rim_px``."""
    old = cv2.dilate(original_mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rim_px + 1,) * 2)
    return old & ~(cv2.dilate(new_mask.astype(np.uint8), disc) > 0)


def error_stats(errors: np.ndarray) -> dict:
    """Max, 99th percentile, mean (grey levels) and share above :data:`GREY_LIMIT` of
    absolute errors (N,)."""
    if not len(errors):
        return {"pixels": 0}
    return {"pixels": int(len(errors)), "max": float(errors.max()), "p99": round(float(np.percentile(errors, 99)), 1),
            "mean": round(float(errors.mean()), 2), "share_over_20": round(float((errors > GREY_LIMIT).mean()), 4)}


def _crop(region: np.ndarray, weight: np.ndarray, size: int = 120) -> tuple[slice, slice]:
    """A ``size`` square around where ``weight`` (H, W) is largest within ``region``."""
    h, w = region.shape
    blurred = cv2.blur(np.where(region, weight + 1.0, 0.0), (size // 2, size // 2))
    cy, cx = np.unravel_index(np.argmax(blurred), blurred.shape)
    y0, x0 = int(np.clip(cy - size // 2, 0, max(0, h - size))), int(np.clip(cx - size // 2, 0, max(0, w - size)))
    return slice(y0, min(h, y0 + size)), slice(x0, min(w, x0 + size))


def run(people: int, samples: int, masks: str, width: int, height: int, seed: int) -> tuple[dict, list]:
    db = PoseDatabase.builtin()
    fills = ("telea", "lines")
    pooled = {(f, m): [] for f in fills for m in ("pose", "pose+shape")}
    by_wall = {(f, wall): [] for f in fills for wall in ("plain", "tiled")}
    per_sample, tiles = [], []
    for k in tqdm(range(people), desc="people", file=sys.stderr):
        rng = np.random.default_rng([seed, k])
        truth = room_background(width, height, seed=seed + k, tiles=bool(k % 2))
        photo = make_synthetic_photo(Body.from_phenotypes(random_adult_phenotypes(rng)), pose_variant=k % 4,
                                     width=width, height=height, seed=seed + k, background=truth)
        settings = AugmentSettings(shape_sigma=1.5, pose_radius_mm=90.0)
        try:
            prep = prepare_person(photo.image, photo.keypoints_2d, ANNOTATED,
                                  photo.mask if masks == "true" else None, db, settings, name=f"person {k}")
        except SkipPerson as e:
            per_sample.append({"person": k, "skipped": str(e)})
            continue
        # Telea, the comparison, over the same hole, everything else alike
        hole = background_hole(prep.mask, prep.fit.silhouette())
        preps = {"lines": prep, "telea": replace(prep, background=fill_hole(photo.image, hole, "telea"))}
        for i in range(samples):
            for mode in ("pose", "pose+shape"):
                var = choose_variation(prep, np.random.default_rng([seed, k, i]), db, settings,
                                       vary_shape=mode == "pose+shape")
                if not var.moved_limbs:
                    per_sample.append({"person": k, "sample": i, "mode": mode, "no_pose_change": var.notes})
                    continue
                row = {"person": k, "sample": i, "mode": mode, "tiles": bool(k % 2),
                       "moved_limbs": list(var.moved_limbs)}
                out = {}
                for f in fills:
                    s = synthesize(preps[f], var)
                    region = vacated_region(photo.mask, s.mask)
                    err = np.abs(grey(s.image) - grey(truth))[region]
                    pooled[(f, mode)].append(err)
                    by_wall[(f, "tiled" if k % 2 else "plain")].append(err)
                    row[f] = error_stats(err)
                    out[f] = s
                per_sample.append(row)
                if mode == "pose" and region.sum() > 50:
                    e = np.abs(grey(out["lines"].image) - grey(truth))
                    e[~region] = 0
                    ys, xs = _crop(region, np.abs(grey(out["telea"].image) - grey(truth)) + e)
                    err_img = np.repeat(np.clip(4 * e, 0, 255).astype(np.uint8)[..., None], 3, 2)
                    tiles.append((row["lines"].get("max", 0),
                                  [out["telea"].image[ys, xs], out["lines"].image[ys, xs], truth[ys, xs],
                                   err_img[ys, xs]]))
    summary = {f"{f} {mode}": error_stats(np.concatenate(v) if v else np.zeros(0)) for (f, mode), v in pooled.items()}
    for mode in ("pose", "pose+shape"):
        maxima = [r["lines"]["max"] for r in per_sample if r.get("mode") == mode and "lines" in r
                  and r["lines"].get("pixels")]
        summary[f"lines {mode}"]["samples_within_20"] = f"{sum(m <= GREY_LIMIT for m in maxima)}/{len(maxima)}"
        summary[f"lines {mode}"]["median_sample_max"] = float(np.median(maxima)) if maxima else None
    walls = {f"{f} {wall} wall (both modes)": error_stats(np.concatenate(v) if v else np.zeros(0))
             for (f, wall), v in by_wall.items()}
    return {"summary": summary, "by_wall": walls, "samples": per_sample}, tiles


def contact(tiles: list, path: str, rows: int = 6) -> None:
    """One row per sample (where its vacated region differs most): old fill | new fill | truth
    | the new fill's error x4, each scaled to 160 px high; the samples of the largest and of
    the smallest new-fill error."""
    tiles = sorted(tiles, key=lambda t: -t[0])
    pick = tiles[: rows // 2] + tiles[-(rows - rows // 2):] if len(tiles) > rows else tiles
    out_rows = []
    for _, panels in pick:
        scale = 160.0 / panels[0].shape[0]
        panels = [cv2.resize(p, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST) for p in panels]
        gap = np.full((160, 4, 3), 255, np.uint8)
        out_rows.append(np.concatenate(sum(([p, gap] for p in panels), [])[:-1], 1))
    width = max(r.shape[1] for r in out_rows)
    out_rows = [np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in out_rows]
    save_png(path, np.concatenate(out_rows, 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--people", type=int, default=6)
    ap.add_argument("--samples", type=int, default=3, help="pose changes per person (each also with a shape change)")
    ap.add_argument("--masks", choices=("true", "grabcut"), default="true",
                    help="the person masks: given (the true ones) or cut out by GrabCut from the joints")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=400)
    ap.add_argument("--seed", type=int, default=26)
    ap.add_argument("--image", help="write the contact image (PNG) here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    result, tiles = run(args.people, args.samples, args.masks, args.width, args.height, args.seed)
    result["config"] = {k: v for k, v in vars(args).items() if k != "image"}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    if args.image and tiles:
        contact(tiles, args.image)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
