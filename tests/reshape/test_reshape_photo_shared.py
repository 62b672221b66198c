"""Real annotated photos (../shared/data/images): fitted joints against the annotations, and
each photo reshaped end to end. Skipped when the shared data is absent."""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from tests.helpers import LIMB_JOINTS, SHARED_DATA, single_person_photos
from vizcraft.body.detect import detect_person
from vizcraft.body.model import KEYPOINTS
from vizcraft.reshape.photo import reshape_photo

DATA = SHARED_DATA
pytestmark = pytest.mark.skipif(not (DATA / "images" / "mmpose_testdata").is_dir(),
                                reason=f"shared photos not found at {DATA / 'images'}")


def test_real_single_person_photos(record_property):
    photos = single_person_photos(DATA)
    assert len(photos) == 10
    lines, good = [], 0
    for path, joints, height in photos:
        image = np.ascontiguousarray(cv2.imread(str(path))[..., ::-1])
        # the annotated person, pointed at as a user would with --person x,y,w,h
        pts = np.array(list(joints.values()))
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.15 * (hi - lo).max()
        box = (lo[0] - pad, lo[1] - pad, hi[0] - lo[0] + 2 * pad, hi[1] - lo[1] + 2 * pad)
        obs = detect_person(image, box, str(path))
        result = reshape_photo(image, {"weight": 8.0, "waist": -3.0}, observation=obs)
        fit = result.fit
        errs = [np.linalg.norm(fit.keypoints_2d[KEYPOINTS.index(j)] - joints[j])
                for j in LIMB_JOINTS if j in joints]
        det = [np.linalg.norm(obs.keypoints[KEYPOINTS.index(j)] - joints[j])
               for j in LIMB_JOINTS if j in joints]
        rel = float(np.mean(errs) / height)
        good += rel <= 0.05
        # each reshapes end to end: same size, changed near the person, finite
        assert result.image.shape == image.shape and result.image.dtype == np.uint8
        assert np.abs(result.image.astype(int) - image.astype(int)).max() > 0
        lines.append(f"{path.parent.name}/{path.name}: fitted joints {100 * rel:.1f} % of body "
                     f"height (detector {100 * np.mean(det) / height:.1f} %), fit {fit.seconds:.1f} s")
    record_property("run_summary", "\n".join(lines + [f"{good} of {len(photos)} within 5 %"]))
    assert good >= 8
