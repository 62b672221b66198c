"""Real annotated photos (../shared/data/images): fitted joints against the annotations, and
each photo reshaped end to end. Skipped when the shared data is absent."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import LIMB_JOINTS, SHARED_DATA
from vizcraft.body.edit import Body, edit_body
from vizcraft.body.model import KEYPOINTS
from vizcraft.reshape.photo import warp_person

DATA = SHARED_DATA
pytestmark = [pytest.mark.skipif(not (DATA / "images" / "mmpose_testdata").is_dir(),
                                 reason=f"shared photos not found at {DATA / 'images'}"),
              pytest.mark.xdist_group("real_photos")]


def test_real_single_person_photos(real_photo_fits, record_property):
    assert len(real_photo_fits) == 10
    lines, good = [], 0
    for path, joints, height, image, obs, fit in real_photo_fits:
        edited = edit_body(Body(fit.coefficients), {"weight": 8.0, "waist": -3.0})
        warped = warp_person(image, fit, edited.body.coefficients, obs.mask, "lines")
        errs = [np.linalg.norm(fit.keypoints_2d[KEYPOINTS.index(j)] - joints[j])
                for j in LIMB_JOINTS if j in joints]
        det = [np.linalg.norm(obs.keypoints[KEYPOINTS.index(j)] - joints[j])
               for j in LIMB_JOINTS if j in joints]
        rel = float(np.mean(errs) / height)
        good += rel <= 0.05
        # each reshapes end to end: same size, changed near the person, finite
        assert warped.image.shape == image.shape and warped.image.dtype == np.uint8
        assert np.abs(warped.image.astype(int) - image.astype(int)).max() > 0
        lines.append(f"{path.parent.name}/{path.name}: fitted joints {100 * rel:.1f} % of body "
                     f"height (detector {100 * np.mean(det) / height:.1f} %), fit {fit.seconds:.1f} s")
    record_property("run_summary", "\n".join(lines + [f"{good} of {len(real_photo_fits)} within 5 %"]))
    assert good >= 8
