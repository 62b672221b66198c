"""Benchmark: how much of a real person the photo reshape's layer holds (issue #26's remnants).

A slimming edit uncovers what lies beside the person; whatever of the person the layer mask
misses stays behind as "background" and shows as a remnant there (a white trouser leg beside
the slimmer leg). Every person of the COCO-style sets of ``../shared/data/images/mmpose_testdata``
that has an annotated segmentation (``coco``, ``ochuman``) and is at least ``--min-height`` px
tall is detected as ``vizcraft reshape`` detects them, picked by their annotated box
(``detect_person(image, person=box)``), and fitted (``fit_person``). Against the annotated
segmentation, for four masks:

* ``detector``: mediapipe's mask (the photo default's mask);
* ``detector+silhouette``: that mask with the fitted body's silhouette, the layer the line warp
  moves (``PreparedWarp.layer_mask``);
* ``grabcut``: the detector's mask refined by GrabCut (``--grabcut``);
* ``grabcut+silhouette``: the layer with ``--grabcut``.

Per mask the median and the worst of ``recall`` (the share of the person's annotated pixels
it holds: what it misses is left behind), ``precision`` (the share of its pixels on the
person: the rest is background that moves with them) and ``iou``, and the seconds GrabCut
takes per person. COCO's polygons are coarse (a few pixels at the outline), so a recall or
precision of 0.95 is about as good as the annotation tells.

    PYTHONPATH=src .venv/bin/python benchmarks/photo_masks.py [--sets coco ochuman] [--min-height 120]

Prints one JSON object (progress on stderr). Nothing is written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.dataset import annotated_mask, read_rgb
from vizcraft.body.detect import DetectionError, detect_person
from vizcraft.body.fit import fit_person
from vizcraft.reshape.masks import grabcut_refine

ROOT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "images" / "mmpose_testdata"
SETS = {"coco": "test_coco.json", "ochuman": "test_ochuman.json"}
MASKS = ("detector", "detector+silhouette", "grabcut", "grabcut+silhouette")


def mask_scores(mask: np.ndarray, truth: np.ndarray) -> dict:
    """``recall``, ``precision`` and ``iou`` of ``mask`` against ``truth`` (both (H, W) bool).

    >>> t = np.zeros((4, 4), bool); t[:2] = True
    >>> m = np.zeros((4, 4), bool); m[:1] = True
    >>> mask_scores(m, t)
    {'recall': 0.5, 'precision': 1.0, 'iou': 0.5}
    """
    inter = float((mask & truth).sum())
    return {"recall": inter / max(float(truth.sum()), 1.0), "precision": inter / max(float(mask.sum()), 1.0),
            "iou": inter / max(float((mask | truth).sum()), 1.0)}


def people(sets: list[str], min_height: float):
    """(set, image annotations, person index, annotated mask) of every person with a segmentation."""
    for name in sets:
        folder = ROOT / name
        for entry in load_annotations(folder / SETS[name], folder):
            for k in range(len(entry.people)):
                truth = annotated_mask(entry, k)
                if truth is None:
                    continue
                rows = np.flatnonzero(truth.any(1))
                if rows[-1] - rows[0] + 1 >= min_height:
                    yield name, entry, k, truth


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    ap.add_argument("--min-height", type=float, default=120.0, help="px: smaller people are left out")
    args = ap.parse_args()
    missing = [str(ROOT / name / SETS[name]) for name in args.sets if not (ROOT / name / SETS[name]).is_file()]
    if missing:
        ap.error(f"the annotated photos are not there: {', '.join(missing)} (../shared/data beside the repository)")
    rows, skipped = [], []
    for name, entry, k, truth in tqdm(list(people(args.sets, args.min_height)), desc="people", file=sys.stderr):
        image = read_rgb(entry.path)
        ys, xs = np.nonzero(truth)
        box = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))
        label = f"{name}/{entry.file_name} person {k}"
        try:
            obs = detect_person(image, person=box, name=label)
            fit = fit_person(obs)
        except DetectionError as e:
            skipped.append({"person": label, "reason": str(e)})
            continue
        if obs.mask is None:
            skipped.append({"person": label, "reason": "the detector gave no mask"})
            continue
        t0 = time.perf_counter()
        refined = grabcut_refine(image, obs.mask)
        grabcut_s = time.perf_counter() - t0
        silhouette = fit.silhouette()
        masks = {"detector": obs.mask, "detector+silhouette": obs.mask | silhouette,
                 "grabcut": refined, "grabcut+silhouette": refined | silhouette}
        rows.append({"person": label, "height_px": box[3], "grabcut_s": round(grabcut_s, 2),
                     **{m: {k2: round(v, 3) for k2, v in mask_scores(masks[m], truth).items()} for m in MASKS}})
    summary = {}
    for m in MASKS:
        summary[m] = {f"{score}_{stat}": round(float(fn([r[m][score] for r in rows])), 3)
                      for score in ("recall", "precision", "iou") for stat, fn in (("median", np.median), ("min", np.min))
                      } if rows else None
    print(json.dumps({"benchmark": "photo_masks", "people": len(rows), "skipped": skipped, "summary": summary,
                      "grabcut_s_median": round(float(np.median([r["grabcut_s"] for r in rows])), 2) if rows else None,
                      "per_person": rows}, indent=1))


if __name__ == "__main__":
    main()
