"""The line measure of issue #26 on real photos (../shared/data/images): the straight
structures beside the person (LSD segments outside them) before and after the photo default's
warp. Skipped when the shared data is absent."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.helpers import SHARED_DATA
from vizcraft.body.edit import Body, edit_body
from vizcraft.reshape.line_warp import detect_lines
from vizcraft.reshape.photo import warp_person
from vizcraft.reshape.warp_quality import segment_straightness

pytestmark = [pytest.mark.shared, pytest.mark.xdist_group("real_photos"),
              pytest.mark.skipif(not (SHARED_DATA / "images" / "mmpose_testdata").is_dir(),
                                 reason=f"shared photos not found at {SHARED_DATA / 'images'}")]

EDIT = {"weight": 10.0}
NEAR = 0.1          # "near the person": a segment with a point within this x height of them


def _near_segments(image, person, height):
    """LSD segments of ``image`` clear of the person (whose profiles would otherwise read the
    person in the original) with a point within NEAR x ``height`` of them."""
    clear = cv2.dilate(person.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (19, 19))) > 0
    segs = detect_lines(image, clear)
    dist = cv2.distanceTransform((~person).astype(np.uint8), cv2.DIST_L2, 5)
    near = []
    for seg in segs:
        pts = np.linspace(seg[:2], seg[2:], 12).round().astype(int)
        if dist[pts[:, 1], pts[:, 0]].min() <= NEAR * height:
            near.append(seg)
    return np.array(near, np.float32).reshape(-1, 4)


def _median_deviation(output, original, segs, maps, person):
    """Median over ``segs`` of the largest deviation (px) from straight in ``output``: the
    original is the reference, so an unmoved photo gives 0 ("before")."""
    moved = cv2.remap(person.astype(np.uint8) * 255, *maps, cv2.INTER_LINEAR) > 127
    res = [r["deviation"] for r in segment_straightness(output, original, segs, moved | person)
           if r["deviation"] is not None]
    return float(np.median(res)) if res else None, len(res)


def test_real_photo_lines_near_the_person_stay_straight(real_photo_fits, record_property):
    rows, medians = [], {"lines": [], "affine": []}
    for path, joints, height, image, obs, fit in real_photo_fits:
        coefficients = edit_body(Body(fit.coefficients), EDIT).body.coefficients
        result = warp_person(image, fit, coefficients, obs.mask, "lines")       # the photo default
        # a detector mask that leaves out limbs its keypoints show is dropped (fitting to the
        # keypoints alone): the fitted silhouette is then the person
        person = fit.silhouette() if obs.mask is None else obs.mask | fit.silhouette()
        segs = _near_segments(image, person, fit.height_px)
        mls = warp_person(image, fit, coefficients, obs.mask, "affine")
        figures = {"lines": _median_deviation(result.image, image, segs, result.maps, person),
                   "affine": _median_deviation(mls.image, image, segs, mls.maps, person)}
        before = _median_deviation(image, image, segs, result.maps, person)[0]
        assert before is None or before < 0.05
        for kind, (med, n) in figures.items():
            if med is not None:
                medians[kind].append(med)
        fmt = {k: "-" if m is None else f"{m:.3f}" for k, (m, _) in figures.items()}
        rows.append(f"{path.parent.name}/{path.name}: {len(segs)} segments near the person; median deviation "
                    f"lines {fmt['lines']} px ({figures['lines'][1]} measured), MLS {fmt['affine']} px")
    record_property("run_summary", "\n".join(rows))
    assert len(medians["lines"]) >= 5                   # most photos have structure near the person
    assert max(medians["lines"]) <= 0.5
    assert max(medians["affine"]) > 1.0                 # the measure sees MLS bend them
