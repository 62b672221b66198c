"""Fitting one frame seen by four calibrated cameras: metric 3D joints and height."""

from __future__ import annotations

import numpy as np
import pytest

from vizcraft.body.detect import detect_person
from vizcraft.body.edit import Body
from vizcraft.body.fit_multiview import fit_multiview, triangulate
from vizcraft.fixtures.humans import MULTIVIEW_PHENOTYPES, make_multiview_frame, multiview_cameras


def test_triangulation_is_exact_for_exact_pixels():
    cams = multiview_cameras(3)
    X = np.random.default_rng(0).uniform(-0.4, 0.4, (6, 3)) + [0, 1, 0]
    assert np.abs(triangulate([c.project(X) for c in cams], cams) - X).max() < 1e-6


def test_four_view_fit_recovers_3d_joints_and_height(record_property):
    body = Body.from_phenotypes(MULTIVIEW_PHENOTYPES)
    images, cams, truth, _ = make_multiview_frame(body)
    obs = [detect_person(im, name=f"view {i}") for i, im in enumerate(images)]
    fit = fit_multiview(obs, cams)
    err = np.linalg.norm(fit.keypoints[:17] - truth[:17], axis=1)
    h_true, h_fit = body.measure()["height"], Body(fit.coefficients).measure()["height"]
    record_property("run_summary", f"four views: 3D joint error mean {1000 * err.mean():.1f} mm, "
                    f"max {1000 * err.max():.1f} mm; height {h_fit:.1f} cm vs {h_true:.1f} cm; {fit.seconds:.1f} s")
    assert err.mean() <= 0.040
    assert abs(h_fit - h_true) <= 2.0
    with pytest.raises(ValueError, match="at least two views"):
        fit_multiview([obs[0], None], cams[:2])
