"""The warp-quality measures: background straightness, edit flicker and consistency."""

from __future__ import annotations

import numpy as np

from vizcraft.body.edit import edit_body
from vizcraft.reshape.photo import warp_person
from vizcraft.reshape.warp import backward_map
from vizcraft.reshape.warp_quality import (
    edit_consistency,
    edit_flicker,
    line_deviation,
    mean_displacement,
)
from vizcraft.synthetic.humans import make_synthetic_clip

H, W = 300, 400
X, Y = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
PERSON = np.zeros((H, W), bool)
PERSON[100:200, 150:250] = True


def test_straight_lines_stay_straight_under_affine_maps_and_bend_under_a_bulge():
    assert line_deviation(X, Y, PERSON) < 1e-6
    assert line_deviation(1.02 * X + 3, 0.98 * Y + 0.01 * X, PERSON) < 1e-3
    r = np.hypot(X - 200, Y - 150) + 1e-6
    bump = 8 * np.exp(-(r / 80) ** 2)
    bent = line_deviation(X + bump * (X - 200) / r, Y + bump * (Y - 150) / r, PERSON)
    assert 2.0 < bent < 8.0                  # bounded by the bump's 8 px
    # an MLS widening of the "person" bends the background near it, less with a wider margin
    src = np.array([[150, 120], [150, 180], [250, 120], [250, 180]], float)
    mx, my = backward_map(W, H, src, src + [[-10, 0], [-10, 0], [10, 0], [10, 0]])
    wide = np.zeros((H, W), bool)
    wide[60:240, 100:300] = True
    assert line_deviation(mx, my, wide) < line_deviation(mx, my, PERSON)


def test_flicker_tells_a_steady_edit_from_a_jittery_one():
    assert mean_displacement(X + 3, Y + 4, PERSON) == 5.0
    steady = 4.0 + 0.5 * np.sin(np.linspace(0, 3, 20))     # a smooth change (the motion)
    jitter = steady + np.where(np.arange(20) % 2, 0.6, -0.6)
    assert edit_flicker(steady) < 0.01 and edit_flicker(jitter) > 1.0


def test_edit_consistency_tells_a_steady_edit_from_a_blinking_one():
    """The true body's +10 kg warp on a rendered clip is the same edit in every frame (CV
    within issue #25's 0.15, the background still); passing every other frame through
    unwarped (a blinking edit) or swaying the background by 2 px is caught."""
    clip = make_synthetic_clip(6, 200, 250)
    edited = edit_body(clip.body, {"weight": 10.0}).body.coefficients
    maps = [warp_person(clip.frames[k], clip.true_fit(k), edited, clip.masks[k]).maps for k in range(6)]
    heights = [clip.height_px] * 6
    steady = edit_consistency(maps, clip.masks, heights)
    assert steady.apparent_edit.mean() > 0.001          # the outline moves out (heavier)
    assert steady.cv <= 0.15 and steady.background_change_px.max() <= 0.5
    y, x = np.mgrid[0:250, 0:200].astype(np.float32)
    blinking = [m if k % 2 == 0 else (x, y) for k, m in enumerate(maps)]
    assert edit_consistency(blinking, clip.masks, heights).cv > 0.5
    swaying = [(mx + 2.0 * (k % 2), my) for k, (mx, my) in enumerate(maps)]
    assert edit_consistency(swaying, clip.masks, heights).background_change_px.min() > 1.5
    assert steady.to_dict()["cv"] == round(steady.cv, 4)
