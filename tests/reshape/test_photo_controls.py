"""The warp controls of an edited shape: only the control vertices are posed, and they land
where posing the whole edited body puts them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vizcraft.body.edit import Body, edit_body
from vizcraft.body.model import POSE_JOINTS, body_model
from vizcraft.reshape.photo import PersonControls, feet_aligned
from vizcraft.synthetic.humans import DEMO_PHENOTYPES, make_synthetic_photo, standing_pose, true_body_fit

EDITS = ({"weight": 10.0, "height": 5.0, "waist": -4.0}, {"weight": -10.0, "waist": -6.0}, {"weight": 25.0},
         {"height": -15.0}, {"height": 15.0, "weight": -15.0})


def crouching_pose() -> np.ndarray:
    """Knees deeply bent, one foot forward: the lowest point is not where a standing body's is."""
    r = standing_pose(0)
    j = {name: i for i, name in enumerate(POSE_JOINTS)}
    r[j["upperleg01.L"]] = [-1.5, 0, 0.05]
    r[j["lowerleg01.L"]] = [1.9, 0, 0]
    r[j["upperleg01.R"]] = [-0.4, 0, -0.05]
    r[j["lowerleg01.R"]] = [1.6, 0, 0]
    return r


@pytest.fixture(scope="module")
def photo():
    return make_synthetic_photo(width=320, height=400)


@pytest.mark.parametrize("pose", ["standing", "stepping", "reaching", "crouching"])
def test_controls_of_an_edited_shape_are_where_the_whole_posed_body_puts_them(photo, pose):
    rotvecs = {"standing": standing_pose(0), "stepping": standing_pose(1), "reaching": standing_pose(2),
               "crouching": crouching_pose()}[pose]
    body = Body.from_phenotypes(DEMO_PHENOTYPES)
    fit = true_body_fit(body, rotvecs, None, photo.camera, (320, 400), photo.height_px)
    controls = PersonControls(fit)
    for edit in EDITS:
        coefficients = edit_body(body, edit).body.coefficients
        whole = feet_aligned(fit.vertices, fit.posed(coefficients))
        expected = fit.project(whole[controls.ids]) + controls.shift
        assert np.abs(controls.targets(coefficients) - expected).max() < 1e-6, (pose, edit)


def test_posed_vertices_are_the_forward_pass_at_those_vertices():
    bm = body_model()
    rng = np.random.default_rng(4)
    ids = np.sort(rng.choice(bm.n_vertices, 300, replace=False))
    c = torch.as_tensor(Body.from_phenotypes(DEMO_PHENOTYPES).coefficients)[None]
    r = torch.as_tensor(crouching_pose())[None]
    with torch.no_grad():
        whole = bm.forward(c, r)["vertices"][:, ids]
        alone = bm.posed_vertices(c, r, ids)
    assert alone.shape == (1, 300, 3)
    assert float((alone - whole).abs().max()) < 1e-12
