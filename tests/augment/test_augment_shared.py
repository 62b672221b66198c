"""augment on the real annotated single-person photos of ../shared/data/images and the real
motion capture of ../shared/data/mocap, end to end. Skipped when the shared data is absent."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.dataset import AugmentJob, annotated_mask, augment_dataset, head_line_of, others_mask
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import AugmentSettings, limb_errors, prepare_person
from vizcraft.body.model import KEYPOINTS

from tests.helpers import SHARED_DATA

DATA = SHARED_DATA
pytestmark = pytest.mark.skipif(not (DATA / "images" / "mmpose_testdata").is_dir()
                                or not (DATA / "mocap").is_dir(),
                                reason=f"shared photos or mocap not found under {DATA}")


def test_real_single_person_photos_augment_end_to_end(tmp_path):
    root = DATA / "images" / "mmpose_testdata"
    entries = []
    for sub, name in (("coco", "test_coco.json"), ("ochuman", "test_ochuman.json")):
        entries += [e for e in load_annotations(root / sub / name) if len(e.people) == 1]
    assert len(entries) == 2
    db = PoseDatabase.from_files(sorted((DATA / "mocap" / "cmu_via_bvh11").glob("131_01.bvh")),
                                 frame_step=0.5)
    job = AugmentJob(tmp_path / "out", n=2, settings=AugmentSettings(shape_sigma=1.5), seed=1)
    report = augment_dataset(entries, job, database=db)
    done = {r["source"] for r in report.samples}
    skipped = {s["image"]: s["reason"] for s in report.skipped}
    # every photo is either augmented or skipped with a stated reason
    assert done | set(skipped) == {e.file_name for e in entries}
    assert len(done) >= 1, skipped
    out = load_annotations(tmp_path / "out" / "annotations.json", tmp_path / "out")
    assert len(out) == len(report.samples)
    sources = {e.file_name: e for e in entries}
    meta = json.loads((tmp_path / "out" / "samples.json").read_text())
    assert meta["pose_database"]["poses"] == len(db)
    for e, rec in zip(out, report.samples):
        img = cv2.imread(str(e.path))
        src = cv2.imread(str(sources[rec["source"]].path))
        assert img.shape == src.shape
        assert np.abs(img.astype(int) - src.astype(int)).mean() > 0.5           # changed
        mask = cv2.imread(str(tmp_path / "out" / rec["mask"]), cv2.IMREAD_GRAYSCALE) > 0
        near = cv2.dilate(mask.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
        p = e.people[0]
        xy = np.rint(p.joints[p.visibility > 0]).astype(int)
        # labels follow the person (annotated joints sit on or next to the mask)
        assert near[xy[:, 1], xy[:, 0]].mean() >= 0.8
        assert rec["shape_offset_norm_sigma"] >= 1.0 - 1e-6
    assert Path(report.outputs["contact_sheet"]).exists()


def test_a_batters_dark_socks_stay_on_his_mask_and_his_fit_on_his_labels():
    """The batter of COCO 196141 wears black socks beside dark shadows: GrabCut around his
    fitted body alone gives them to the background, and a refit to that mask pulls his fitted
    ankles off their labels (a moved leg would lose its foot and its label)."""
    root = DATA / "images" / "mmpose_testdata" / "coco"
    entry = next(e for e in load_annotations(root / "test_coco.json", root) if e.file_name == "000000196141.jpg")
    image = cv2.imread(str(root / entry.file_name))[..., ::-1].copy()
    kp, conf = entry.people[0].fitter_keypoints()
    prep = prepare_person(image, kp, conf, None, None, AugmentSettings(), others_mask(entry, 0))
    assert prep.mask_source == "grabcut"
    for name in ("left_ankle", "right_ankle"):
        x, y = np.rint(kp[KEYPOINTS.index(name)]).astype(int)
        assert prep.mask[y - 2:y + 3, x - 2:x + 3].all(), name
    errors = limb_errors(prep.fit, kp, conf)
    assert errors["leg.L"] <= 0.05 and errors["leg.R"] <= 0.05, errors


def test_a_head_labelled_at_neck_and_crown_is_on_the_mask():
    """AI Challenger labels a head by its neck and crown only: the fit has no keypoint on it
    and may turn it out of its place, so GrabCut around the fitted body alone leaves the
    woman's face out of her mask (a shape change would paint the fill over her neck)."""
    root = DATA / "images" / "mmpose_testdata" / "aic"
    entry = load_annotations(root / "test_aic.json", root)[0]
    person = entry.people[2]
    line = head_line_of(person)
    assert line is not None
    image = cv2.imread(str(root / entry.file_name))[..., ::-1].copy()
    kp, conf = person.fitter_keypoints()
    prep = prepare_person(image, kp, conf, None, None, AugmentSettings(), others_mask(entry, 2), head_line=line)
    neck, top = line
    for t in (0.3, 0.5, 0.7):                  # chin, mouth, eyes
        x, y = np.rint(neck + t * (top - neck)).astype(int)
        assert prep.mask[y - 2:y + 3, x - 2:x + 3].all(), t


def test_the_other_people_keep_their_pixels_in_a_persons_samples(tmp_path):
    """OCHuman labels each person's segmentation: augment cuts the person out by it (not
    GrabCut), and the other people, in front or beside, keep every pixel in the person's
    samples (a shape change of the person behind must not drag the one in front with it)."""
    root = DATA / "images" / "mmpose_testdata" / "ochuman"
    # the Spanish player behind the Croatian: his shape changes, the Croatian's pixels stay
    entry = next(e for e in load_annotations(root / "test_ochuman.json", root) if e.file_name == "003896.jpg")
    job = AugmentJob(tmp_path / "out", n=2, settings=AugmentSettings(shape_sigma=1.5), seed=0, person=1)
    report = augment_dataset([entry], job, database=None)
    assert len(report.samples) == 2 and {r["mask_source"] for r in report.samples} == {"annotation"}
    source = cv2.imread(str(entry.path))
    others = annotated_mask(entry, 0) & ~annotated_mask(entry, 1)
    assert others.sum() > 10_000
    for rec in report.samples:
        out = cv2.imread(str(tmp_path / "out" / rec["image"]))
        assert np.abs(out.astype(int) - source).max(-1)[~others].max() > 20          # the person changed
        # JPEG-compressed: the others' pixels agree up to its noise, none moved
        assert np.percentile(np.abs(out.astype(int) - source).max(-1)[others], 99) <= 12
    # the written annotations carry each sample's segmentation: the varied person's is the
    # sample's mask, the other's the source's (their pixels did not move)
    written = load_annotations(tmp_path / "out" / "annotations.json", tmp_path / "out")
    for e, rec in zip(written, report.samples):
        mask = cv2.imread(str(tmp_path / "out" / rec["mask"]), cv2.IMREAD_GRAYSCALE) > 127
        assert np.array_equal(annotated_mask(e, 1), mask)
        assert np.array_equal(annotated_mask(e, 0), annotated_mask(entry, 0))
