"""The warp-quality measures: background straightness and edit flicker."""

from __future__ import annotations

import numpy as np

from vizcraft.reshape.warp import backward_map
from vizcraft.reshape.warp_quality import edit_flicker, line_deviation, mean_displacement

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
