"""Fitting one frame seen by four calibrated cameras: metric 3D joints and height."""

from __future__ import annotations

import numpy as np
import pytest

from vizcraft.body.detect import detect_person
from vizcraft.body.edit import Body
from vizcraft.body.fit_multiview import fit_multiview, triangulate
from vizcraft.synthetic.humans import MULTIVIEW_PHENOTYPES, make_multiview_frame, multiview_cameras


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


def test_feature_tracks_pull_the_multiview_fit_onto_their_pixels(record_property):
    """KLT-style feature tracks in a calibrated multi-view fit: the tracked vertices' projections
    must end up on their pixels (here the true body's at the frame), closer than without."""
    import torch

    from vizcraft.body.fit import fit_vertex_ids
    from vizcraft.body.fit_multiview import MultiViewFit
    from vizcraft.body.model import body_model
    from vizcraft.synthetic.humans import make_multiview_clip
    from vizcraft.reshape.schedules import tracking_schedules

    clip = make_multiview_clip(3, 4, 240, 300)
    sched = tracking_schedules()
    obs = [detect_person(clip.views[v][2], name=f"view {v}") for v in range(4)]
    start = MultiViewFit(clip.body.pca(), clip.body.coefficients, clip.rotvecs[0], clip.translations[0],
                         np.zeros((0, 3)), np.zeros((0, 3)))
    ids = fit_vertex_ids(sched.first)
    chosen = np.arange(0, len(ids), 40)                        # 50 of the fitter's vertices
    with torch.no_grad():
        true_verts = body_model().forward(torch.as_tensor(clip.body.coefficients)[None],
                                          torch.as_tensor(clip.rotvecs[2])[None])["vertices"][0].numpy()
    true_verts = true_verts[ids[chosen]] + clip.translations[2]
    points = [(chosen, cam.project(true_verts)) for cam in clip.cameras]

    def reprojection_px(fit):
        with torch.no_grad():
            v = body_model().forward(torch.as_tensor(fit.coefficients)[None],
                                     torch.as_tensor(fit.rotvecs)[None])["vertices"][0].numpy()
        v = v[ids[chosen]] + fit.translation
        return float(np.mean([np.linalg.norm(cam.project(v) - uv, axis=1).mean()
                              for cam, (_, uv) in zip(clip.cameras, points)]))

    settings = sched.follow_fixed
    without = fit_multiview(obs, clip.cameras, settings, init=start, smooth_to=start)
    with_points = fit_multiview(obs, clip.cameras, settings, init=start, smooth_to=start, points=points)
    a, b = reprojection_px(without), reprojection_px(with_points)
    record_property("run_summary", f"multi-view feature tracks: tracked vertices {a:.1f} px from their "
                    f"pixels without the term, {b:.1f} px with it")
    assert "points" in with_points.losses and "points" not in without.losses
    assert b < 0.7 * a and b < 3.0
