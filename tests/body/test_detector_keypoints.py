"""The detector keypoint regressor: where mediapipe puts its keypoints on an Anny body."""

from __future__ import annotations

import numpy as np

from vizcraft.body.detector_keypoints import detector_regressor, save_regressor
from vizcraft.synthetic.keypoint_calibration import coco_weights, collect, keypoint_errors, solve


def test_the_shipped_regressor_predicts_the_detector_better_than_anatomy():
    """On renders it was not made from (other bodies, the built-in poses varied, cameras all
    round), the calibrated regressor lands nearer mediapipe's keypoints than Anny's COCO one,
    most of all at the hips and ears, whose conventions differ most."""
    held_out = collect(n_bodies=2, poses_per_body=2, seed=12345)
    assert len(held_out.uv) >= 12
    coco, calibrated = keypoint_errors(coco_weights(), held_out), keypoint_errors(detector_regressor().numpy(), held_out)
    assert np.nanmean(calibrated[:, :17]) < 0.9 * np.nanmean(coco[:, :17])
    hips_ears = [3, 4, 11, 12]
    assert np.nanmean(calibrated[:, hips_ears]) < 0.8 * np.nanmean(coco[:, hips_ears])


def test_solving_keeps_weights_summing_to_one_and_fits_its_samples(tmp_path):
    samples = collect(n_bodies=1, poses_per_body=2, seed=7)
    W = solve(samples, min_samples=4)      # eight renders: enough for a fit to its own samples
    assert np.allclose(W.sum(1), 1.0, atol=1e-6)
    assert not ((W != 0) & (coco_weights() == 0)).any()      # only on the COCO regressor's vertices
    assert np.nanmean(keypoint_errors(W, samples)[:, :17]) < np.nanmean(keypoint_errors(coco_weights(), samples)[:, :17])
    path = save_regressor(W, tmp_path / "r.npz")
    with np.load(path) as z:
        back = np.zeros(tuple(z["shape"]))
        back[z["rows"], z["cols"]] = z["values"]
    assert np.allclose(back, W)
