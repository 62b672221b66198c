"""Benchmark: augment on real annotated photos (issue #26) - does the person mask hold the
labelled limbs, does the fit stay on the labels, and do a moved limb's new labels lie on the
moved person.

Every person at least ``--min-height`` px tall in the COCO-style sets of
``../shared/data/images/mmpose_testdata`` (``coco``, the set augment was tuned on; ``aic``,
``crowdpose`` and ``ochuman``, never tuned on) is prepared as ``vizcraft augment`` does
with each person mask augment can use: the annotation's segmentation, where the set has
one (COCO, OCHuman: what augment uses there); GrabCut around the fitted body keeping the
labelled forearms, thighs and shins as person (``AugmentSettings.keep_labelled_limbs``) and
a head labelled by its neck and crown (``head_line``), what augment uses without one; and
GrabCut around the fitted body alone, for comparison. Other people are kept out of the mask
(``others_mask``). For each:

* ``joints_on_mask``: the share of the visible-labelled elbows, wrists, knees and ankles
  within 2 px of the person mask (a limb the mask misses is left behind when it moves, and
  pulls the refit off its label); ``heads_on_mask``: of the people labelled by neck and
  crown, those whose mask holds the line's middle (their face);
* ``limbs_off_labels``: limbs whose fitted joints lie more than 5 % of the height off their
  labels (``limb_errors``), counted over all limbs of all people;
* ``free_limbs``: limbs a pose change may move; ``fit_notes``: people whose mask refit was
  refused for pulling a limb off its labels.

With the mask augment uses, ``--samples`` seeded pose changes per person (no shape change):
``moved_labels_on_mask``, the share of the moved limbs' labelled joints whose new labels lie
within 2 % of the height of the sample's person mask.

    PYTHONPATH=src .venv/bin/python benchmarks/augment_photos.py [--sets coco aic] [--samples 2]

Prints one JSON object (progress on stderr). Nothing is written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from vizcraft.augment.annotation_model import skip_reason
from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.dataset import annotated_mask, head_line_of, others_mask, read_rgb
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import (
    LIMBS,
    AugmentSettings,
    SkipPerson,
    choose_variation,
    limb_errors,
    prepare_person,
    synthesize,
)
from vizcraft.body.model import KEYPOINTS

ROOT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "images" / "mmpose_testdata"
SETS = {"coco": "test_coco.json", "aic": "test_aic.json", "crowdpose": "test_crowdpose.json",
        "ochuman": "test_ochuman.json"}
LIMB_JOINTS = ("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_knee", "right_knee",
               "left_ankle", "right_ankle")
VARIANTS = {"annotated_segmentation": None, "grabcut_keeping_labelled_limbs": True, "grabcut_alone": False}


def joints_on_mask(mask: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray,
                   tolerance_px: int = 2) -> tuple[int, int]:
    """(on, labelled): how many visible-labelled :data:`LIMB_JOINTS` lie within
    ``tolerance_px`` of ``mask`` (H, W) bool, of how many."""
    near = cv2.dilate(mask.astype(np.uint8), np.ones((2 * tolerance_px + 1,) * 2, np.uint8)) > 0
    h, w = mask.shape
    on = n = 0
    for name in LIMB_JOINTS:
        i = KEYPOINTS.index(name)
        if confidence[i] < 1:
            continue
        x, y = np.rint(keypoints[i]).astype(int)
        n += 1
        on += bool(0 <= x < w and 0 <= y < h and near[y, x])
    return on, n


def moved_labels_on_mask(sample, keypoints: np.ndarray, confidence: np.ndarray, height_px: float) -> tuple[int, int]:
    """(on, moved): how many labelled joints of the sample's moved limbs have their new label
    within 2 % of ``height_px`` of the sample's person mask."""
    names = {n for limb in sample.variation.moved_limbs for pair in LIMBS[limb][1].values() for n in pair[1:]}
    ids = [KEYPOINTS.index(n) for n in names if confidence[KEYPOINTS.index(n)] > 0]
    if not ids:
        return 0, 0
    r = max(1, int(round(0.02 * height_px)))
    near = cv2.dilate(sample.mask.astype(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)) > 0
    h, w = near.shape
    xy = np.rint(sample.map_points(keypoints[ids])).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    on = int(near[xy[inside, 1], xy[inside, 0]].sum())
    return on, len(ids)


def _people(sets: list[str], min_height: float):
    for name in sets:
        folder = ROOT / name
        for entry in load_annotations(folder / SETS[name], folder):
            for k, person in enumerate(entry.people):
                if not skip_reason(person, entry.width, entry.height, min_height):
                    yield name, entry, k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    ap.add_argument("--samples", type=int, default=2, help="pose changes per person (default variant)")
    ap.add_argument("--min-height", type=float, default=64.0)
    args = ap.parse_args()
    if not ROOT.is_dir():
        sys.exit(f"{ROOT}: the shared annotated photos are not there")
    t0 = time.perf_counter()
    database = PoseDatabase.builtin()
    people = list(_people(args.sets, args.min_height))
    totals = {s: {v: {"joints_on": 0, "joints": 0, "limbs_off": 0, "limbs": 0, "free": 0, "fit_notes": 0,
                      "people": 0, "skipped": 0, "heads": 0, "heads_on": 0} for v in VARIANTS} for s in args.sets}
    moved = {s: {"on": 0, "labels": 0, "samples": 0} for s in args.sets}
    rows = []
    for set_name, entry, k in tqdm(people, desc="people", file=sys.stderr):
        image = read_rgb(entry.path)
        kp, conf = entry.people[k].fitter_keypoints()
        row = {"set": set_name, "image": entry.file_name, "person": k}
        segmentation = annotated_mask(entry, k)
        for variant, keep in VARIANTS.items():
            t = totals[set_name][variant]
            if keep is None and segmentation is None:
                continue
            settings = AugmentSettings(keep_labelled_limbs=bool(keep))
            try:
                prep = prepare_person(image, kp, conf, segmentation if keep is None else None, database, settings,
                                      others_mask(entry, k), name=f"{entry.file_name} person {k}",
                                      head_line=head_line_of(entry.people[k]) if keep else None,
                                      mask_source="annotation" if keep is None else "given")
            except (SkipPerson, ValueError) as e:
                t["skipped"] += 1
                row[variant] = {"skipped": str(e)}
                continue
            on, n = joints_on_mask(prep.mask, kp, conf)
            line = head_line_of(entry.people[k])
            if line is not None:
                x, y = np.rint(line.mean(0)).astype(int)
                t["heads"] += 1
                t["heads_on"] += bool(prep.mask[y, x])
            off = [limb for limb, e in limb_errors(prep.fit, kp, conf).items() if e > settings.max_limb_error]
            t["people"] += 1
            t["joints_on"] += on
            t["joints"] += n
            t["limbs_off"] += len(off)
            t["limbs"] += len(LIMBS)
            t["free"] += len(prep.free_limbs)
            t["fit_notes"] += bool(prep.notices)
            row[variant] = {"joints_on_mask": f"{on}/{n}", "limbs_off_labels": off,
                            "free_limbs": list(prep.free_limbs), "fit_notes": prep.notices}
            if keep is False or (keep and segmentation is not None):
                continue            # the pose changes: with the mask augment uses
            for i in range(args.samples):
                var = choose_variation(prep, np.random.default_rng([0, k, i]), database, settings, vary_shape=False)
                if not var.moved_limbs:
                    continue
                sample = synthesize(prep, var)
                on, n = moved_labels_on_mask(sample, kp, conf, prep.height_px)
                m = moved[set_name]
                m["on"] += on
                m["labels"] += n
                m["samples"] += 1
        rows.append(row)
    summary = {}
    for s in args.sets:
        summary[s] = {}
        for variant in VARIANTS:
            t = totals[s][variant]
            if not t["people"] and not t["skipped"]:
                continue                       # no segmentation in this set
            summary[s][variant] = {
                "people": t["people"], "skipped": t["skipped"],
                "joints_on_mask": round(t["joints_on"] / max(t["joints"], 1), 3),
                "heads_on_mask": f"{t['heads_on']}/{t['heads']}" if t["heads"] else None,
                "limbs_off_labels": f"{t['limbs_off']}/{t['limbs']}",
                "free_limbs": t["free"], "people_with_refit_refused": t["fit_notes"]}
        m = moved[s]
        summary[s]["pose_changes"] = {"samples": m["samples"], "moved_labels_on_mask":
                                      round(m["on"] / m["labels"], 3) if m["labels"] else None}
    print(json.dumps({"summary": summary, "people": rows,
                      "config": {"sets": args.sets, "samples": args.samples, "min_height": args.min_height},
                      "seconds": round(time.perf_counter() - t0, 1)}, indent=1))


if __name__ == "__main__":
    main()
