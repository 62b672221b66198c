"""The background's repeats fill a hole (issue #26): a tiled wall behind a person comes back
tile for tile, and what does not repeat is left to the other fills."""

from __future__ import annotations

import cv2
import numpy as np

from vizcraft.reshape.repeats import fill_from_repeats, local_repeat_offsets, repeat_offsets
from vizcraft.synthetic.humans import room_background

TILE = 400 // 14                     # room_background's tile at 320 x 400


def _grey(image):
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float64)


def _hole(center, axes, angle=0):
    hole = np.zeros((400, 320), np.uint8)
    cv2.ellipse(hole, center, axes, angle, 0, 360, 1, -1)
    return hole.astype(bool)


def _covered(truth, hole):
    image = truth.copy()
    image[hole] = (70, 60, 160)                                   # the "person"
    return image


def test_a_tiled_walls_two_periods_are_found_beside_a_leg_down_into_the_floor():
    """Over the wall and the floor together the wall's vertical period is no repeat (the floor
    does not repeat at it); the windows on the wall find it, and the horizontal one."""
    truth = room_background(320, 400, seed=3, tiles=True)
    hole = _hole((150, 260), (12, 70))
    offsets = {tuple(abs(v) for v in d) for d in local_repeat_offsets(_grey(_covered(truth, hole)), hole)}
    assert (TILE, 0) in offsets and (0, TILE) in offsets, offsets


def test_noise_has_no_repeats():
    grey = cv2.GaussianBlur(np.random.default_rng(0).normal(128, 20, (200, 200)), (0, 0), 1.0)
    assert len(repeat_offsets(grey, np.ones((200, 200), bool))) == 0


def test_a_grout_crossing_hidden_under_a_hole_comes_back_tile_for_tile():
    """A hand-sized hole on the tiled wall over a crossing of two grout lines (x 126, y 140):
    nearly all of it is filled from the repeats, within the wall's noise of the truth, the
    crossing included."""
    truth = room_background(320, 400, seed=3, tiles=True)
    hole = _hole((128, 142), (14, 11), 20)
    out, filled = fill_from_repeats(_covered(truth, hole), hole)
    assert filled[hole].mean() > 0.95, filled[hole].mean()
    err = np.abs(_grey(out) - _grey(truth))
    assert err[filled].max() <= 8, err[filled].max()
    assert filled[140, 126] and err[139:142, 125:128].max() <= 8


def test_what_does_not_repeat_is_left_to_the_callers_fill():
    """A leg from the tiled wall across the skirting board into the floor, a foot over the
    image's lower edge, and an arm over the door frame's side: every pixel the repeats fill is within 20 grey levels of the truth
    (the floor's boards are not carried up onto the wall, nor the wall down past the foot,
    whose far side is beyond the image, the tiles not across the frame: what the repeats
    cannot tell is left to the other fills)."""
    truth = room_background(320, 400, seed=3, tiles=True)
    leg = _hole((150, 300), (10, 50))
    arm = _hole((83, 150), (18, 7))                               # the frame's side at x 80-84
    foot = _hole((150, 340), (12, 66))                            # down to the lower edge
    for hole in (leg, foot, arm):
        out, filled = fill_from_repeats(_covered(truth, hole), hole)
        assert filled.sum() > 0.5 * hole.sum()
        err = np.abs(_grey(out) - _grey(truth))
        assert err[filled].max() <= 20, err[filled].max()
    frame = np.zeros_like(arm)
    frame[:, 80:85] = True
    assert (frame & arm).sum() > 50                               # the arm does hide the frame


def test_a_wide_structure_hidden_deep_in_the_hole_is_not_tiled_over():
    """A tiled wall (period 40) with a door frame 30 px wide running down through a hole
    112 px square: deep in the hole no known pixel near tells the frame from the tiles, and
    across it the tiles either side agree. Along the frame its sources say frame, so the two
    offsets disagree there and the pixel is left to the other fills; no filled pixel is more
    than 20 grey levels off."""
    rng = np.random.default_rng(0)
    truth = np.full((400, 400, 3), 200.0, np.float32)
    truth[::40] = truth[1::40] = 140.0                             # grout
    truth[:, ::40] = truth[:, 1::40] = 140.0
    truth[:, 185:215] = (150.0, 110.0, 80.0)                       # the frame, in front
    truth += cv2.GaussianBlur(rng.normal(0, 4, (400, 400)).astype(np.float32), (0, 0), 1.0)[..., None]
    truth = np.clip(truth, 0, 255).astype(np.uint8)
    hole = np.zeros((400, 400), bool)
    hole[144:256, 144:256] = True
    # the offsets found, and the wall's two periods with the one across the frame first
    for offsets in (None, np.array([[40, 0], [0, 40]])):
        out, filled = fill_from_repeats(_covered(truth, hole), hole, offsets)
        err = np.abs(_grey(out) - _grey(truth))
        assert filled.sum() > 0.3 * hole.sum()                     # the tiles either side come back
        assert err[filled].max() <= 20, (err[filled].max(), (err[filled] > 20).sum())


def test_a_walls_second_period_is_not_crowded_out_by_multiples_of_its_first():
    """A 1080p wall tiled 53 x 52 px, searched at a quarter size: a window's best offsets can
    be the vertical period and its multiples, which add nothing the fill's own multiples do
    not reach, and crowd out the horizontal period (a quarter of a tall hole would stay
    unfilled). Multiples of a kept offset give way."""
    img = np.full((1080, 1920, 3), 200, np.uint8)
    img[::52] = 140
    img[:, ::53] = 140
    img = np.clip(img + np.random.default_rng(0).normal(0, 2, (1080, 1920, 1)), 0, 255).astype(np.uint8)
    hole = np.zeros((1080, 1920), bool)
    hole[300:800, 800:1000] = True
    out, filled = fill_from_repeats(img, hole)
    assert filled[hole].mean() > 0.95, filled[hole].mean()
    assert np.abs(out.astype(int) - img)[filled].max() <= 12


def test_two_colours_of_one_grey_are_not_mixed():
    """A checker of red and green tiles of the same grey, with dark grout every 20 px: in
    grey the wall repeats every 20 px, in colour every 40 (or diagonally). No pixel is filled
    with a mix of the two colours: every filled pixel is within 20 levels of the truth in
    every channel."""
    yy, xx = np.mgrid[0:240, 0:240]
    red = (yy // 20 + xx // 20) % 2 == 0
    truth = np.where(red[..., None], np.array([200, 100, 100]), np.array([100, 150, 105])).astype(np.uint8)
    truth[(yy % 20 == 0) | (xx % 20 == 0)] = (60, 60, 60)
    hole = np.zeros((240, 240), bool)
    hole[95:135, 100:125] = True
    out, filled = fill_from_repeats(_covered(truth, hole), hole)
    err = np.abs(out.astype(int) - truth).max(-1)
    assert filled.sum() > 0.3 * hole.sum()
    assert err[filled].max() <= 20, err[filled].max()
