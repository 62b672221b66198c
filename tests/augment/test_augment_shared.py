"""augment on the real annotated single-person photos of ../shared/data/images and the real
motion capture of ../shared/data/mocap, end to end. Skipped when the shared data is absent."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.dataset import AugmentJob, augment_dataset
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import AugmentSettings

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
