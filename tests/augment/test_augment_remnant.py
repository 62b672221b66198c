"""A moved limb leaves no remnant (issue #26): where it was, the sample shows the background.

Rendered people on rooms whose people-free image is known; the error is measured over the
pixels of the original person that the new pose leaves uncovered (the new person grown by
2 px left out), as in ``benchmarks/augment_remnant.py``."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vizcraft.augment.background import (
    _chain_line,
    background_hole,
    continue_lines,
    fill_hole,
    pair_line_ends,
)
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import AugmentSettings, choose_variation, prepare_person, synthesize
from vizcraft.body.edit import Body
from vizcraft.reshape.line_warp import detect_lines, nan_median_first_axis
from vizcraft.synthetic.humans import make_synthetic_photo, random_adult_phenotypes, room_background


def _grey(image):
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float64)


def _vacated(original_mask, new_mask):
    old = cv2.dilate(original_mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return old & ~(cv2.dilate(new_mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0)


def _benchmark_person(k, w=320, h=400):
    """``benchmarks/augment_remnant.py``'s person ``k`` (seed 26; odd people on a tiled wall,
    even ones on a plain wall): (true background, photo, pose database, settings, prepared
    person)."""
    truth = room_background(w, h, seed=26 + k, tiles=bool(k % 2))
    body = Body.from_phenotypes(random_adult_phenotypes(np.random.default_rng([26, k])))
    photo = make_synthetic_photo(body, pose_variant=k % 4, width=w, height=h, seed=26 + k, background=truth)
    db = PoseDatabase.builtin()
    settings = AugmentSettings(shape_sigma=1.5, pose_radius_mm=90.0)
    prep = prepare_person(photo.image, photo.keypoints_2d, np.r_[np.ones(17), np.zeros(6)], photo.mask, db, settings)
    return truth, photo, db, settings, prep


def _benchmark_sample(k, i, vary_shape, w=320, h=400):
    """Person ``k``'s sample ``i`` of ``benchmarks/augment_remnant.py`` (a pose change, with a
    shape change when ``vary_shape``): (true background, photo, prepared person, sample, the
    vacated region)."""
    truth, photo, db, settings, prep = _benchmark_person(k, w, h)
    var = choose_variation(prep, np.random.default_rng([26, k, i]), db, settings, vary_shape=vary_shape)
    assert var.moved_limbs, var.notes
    sample = synthesize(prep, var)
    return truth, photo, prep, sample, _vacated(photo.mask, sample.mask)


def test_a_moved_leg_leaves_the_true_background_behind():
    """Benchmark person 4 (a plain wall with a door frame, skirting board and floor boards),
    its first pose change (the left leg): every vacated pixel within 20 grey levels of the
    true background; the plain Telea fill of the same hole leaves a smear well beyond that."""
    k = 4
    truth, photo, db, settings, prep = _benchmark_person(k)
    var = choose_variation(prep, np.random.default_rng([26, k, 0]), db, settings, vary_shape=False)
    assert var.moved_limbs, var.notes
    sample = synthesize(prep, var)
    region = _vacated(photo.mask, sample.mask)
    assert region.sum() > 300                     # the leg really moved off its old place
    err = np.abs(_grey(sample.image) - _grey(truth))[region]
    assert err.max() <= 20.0, (err.max(), np.percentile(err, 99))
    hole = background_hole(prep.mask, prep.fit.silhouette())
    telea = replace(prep, background=fill_hole(photo.image, hole, "telea"))
    old = np.abs(_grey(synthesize(telea, var).image) - _grey(truth))[region]
    assert old.max() > 40.0 and (old > 20).mean() > 0.01
    # with a shape change too: the same, and the background beyond the person's old and new
    # places is the photo's own, pixel for pixel (the shape warp moves the person only)
    var = choose_variation(prep, np.random.default_rng([26, k, 0]), db, settings)
    assert var.moved_limbs and np.linalg.norm(var.shape_offset) > 1.0
    sample = synthesize(prep, var)
    region = _vacated(photo.mask, sample.mask)
    assert np.abs(_grey(sample.image) - _grey(truth))[region].max() <= 20.0
    near = cv2.dilate((hole | sample.mask).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert np.array_equal(sample.image[~near], photo.image[~near])
    # a background plate the user gives: where the person was and all around shows the plate
    plate = room_background(*photo.image.shape[1::-1], seed=99, tiles=True)
    onto = synthesize(prep, var, plate)
    away = ~(cv2.dilate(onto.mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)      # the carried rim
    assert np.abs(_grey(onto.image) - _grey(plate))[away].max() <= 1.0


def test_the_person_pixels_a_pose_change_keeps_are_in_the_samples_mask():
    """Benchmark person 1 at 1920x1080, its first pose change (the right arm): the person
    mesh simplifies the mask's outline, so strands of hair beside the head lie outside it,
    but the sample shows them where they were and its mask must hold them (else the
    benchmark's measure counts them as vacated, 126 grey levels off the background). Every
    pixel of the person that the sample shows unchanged is labelled as the person."""
    truth, photo, prep, sample, _ = _benchmark_sample(1, 0, vary_shape=False, w=1920, h=1080)
    shown = photo.mask & (sample.image == photo.image).all(-1)
    unlabelled = shown & ~sample.mask
    assert shown.sum() > 10000 and unlabelled.sum() == 0, unlabelled.sum()


def test_a_grout_line_read_beside_the_holes_rim_keeps_its_core_where_it_crosses_another():
    """Benchmark person 3's third pose change (both legs): the vertical grout line at x 126 is
    carried on down behind the old leg from its left edge, whose surface 3 px out falls in
    the hole. Read a pixel nearer, that surface is the tiles either side, so the edge is a
    thin line's and its core (the grout) stays in front of the horizontal grout's strip where
    the two cross at y 252 (taken for an edge between two surfaces, it fades into the tiles
    over 4 px: 34 grey levels)."""
    truth, photo, prep, sample, region = _benchmark_sample(3, 2, vary_shape=False)
    assert region[246:258, 124:129].sum() > 20       # the crossing is uncovered
    err = np.abs(_grey(sample.image) - _grey(truth))[region]
    assert err.max() <= 20.0, (err.max(), np.percentile(err, 99))


def test_a_shelf_ending_beside_a_slimmer_shoulder_is_not_drawn_on_behind_it():
    """Benchmark person 2: the shelf ends 7 px beside the shoulder, plain wall between; with
    a shape change the slimmer shoulder uncovers the wall at the shelf's height, which stays
    wall (within 20 grey levels of the truth): the shelf, which nothing shows going on
    behind the person, is not carried on into the hole."""
    k = 2
    truth, photo, db, settings, prep = _benchmark_person(k)
    var = choose_variation(prep, np.random.default_rng([26, k, 0]), db, settings)
    assert var.moved_limbs and np.linalg.norm(var.shape_offset) > 1.0
    sample = synthesize(prep, var)
    region = _vacated(photo.mask, sample.mask)
    shelf_rows = np.zeros_like(region)
    shelf_rows[125:150] = True                       # the shelf lies at y 138-142
    assert (region & shelf_rows).sum() > 50          # the shoulder really uncovered wall there
    err = np.abs(_grey(sample.image) - _grey(truth))[region]
    assert err.max() <= 20.0, (err.max(), np.percentile(err, 99))


def test_a_grout_line_seen_beside_a_thin_strip_of_the_hole_comes_back_from_the_walls_period():
    """Benchmark person 1 on the tiled wall, its first pose change (the right arm): the
    horizontal grout line at y 140 crosses a thin strip of the hole left of the torso, whose
    far side is the torso's hole, so no line pairs across it; the wall's period, found
    beside the person, brings the line back (the fill without the repeats leaves 48 grey
    levels there). Every vacated pixel within 20 grey levels of the truth."""
    truth, photo, prep, sample, region = _benchmark_sample(1, 0, vary_shape=False)
    assert region[139:142].sum() > 3                 # the moved arm uncovers the grout line's row
    err = np.abs(_grey(sample.image) - _grey(truth))[region]
    assert err.max() <= 20.0, (err.max(), np.percentile(err, 99))


def test_a_shelf_ending_a_few_pixels_beside_the_person_is_not_painted_on_into_them(record_property):
    """Benchmark person 1 on the tiled wall: the shelf ends 4-6 px beside the hand, plain
    wall between. That narrow band of wall is the shelf's own lower colour, not a crossing
    structure (grout across grout), so the shelf is not painted on behind the person, where
    the background a moved arm uncovers would show it. The grout line that runs behind the
    shelf there is not known to go on and is not drawn; that is not what this test is about."""
    truth = room_background(320, 400, seed=27, tiles=True)
    body = Body.from_phenotypes(random_adult_phenotypes(np.random.default_rng([26, 1])))
    photo = make_synthetic_photo(body, pose_variant=1, width=320, height=400, seed=27, background=truth)
    hole = cv2.dilate(photo.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    shelf = np.zeros_like(hole)
    shelf[138:143, 150:210] = True                   # the shelf's rows, left of its end at x 209
    assert (hole & shelf).sum() > 150 and not (hole[138:143, 209:214]).any()
    assert _grey(truth)[hole & shelf].min() > 120                 # wall and grout, no shelf
    shelf_coloured = _grey(fill_hole(photo.image, hole)) < 120      # the shelf is ~95 grey
    record_property("run_summary", f"shelf-coloured pixels in the hole: {(shelf_coloured & hole & shelf).sum()}")
    assert (shelf_coloured & hole & shelf).sum() <= 15, (shelf_coloured & hole & shelf).sum()


def test_grout_lines_are_carried_across_a_hole():
    """A tiled wall with a leg-sized hole over it: the grout lines crossing the hole are
    painted across (pairs of collinear pieces found on both sides): under 2.5 % of the hole
    more than 20 grey levels off the truth (what is left: a grout line that runs inside the
    hole along its length, found on one side only), Telea at least three times as many."""
    truth = room_background(320, 400, seed=3, tiles=True)
    hole = np.zeros((400, 320), bool)
    cv2.ellipse(hole.view(np.uint8), (150, 200), (12, 70), 8, 0, 360, 1, -1)
    image = truth.copy()
    image[hole] = (70, 60, 160)                                   # the "person"
    exclude = cv2.dilate(hole.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    lines = detect_lines(image, exclude)
    pairs = pair_line_ends(lines, hole, image)
    assert len(pairs) >= 6                                       # both edges of >= 3 grout lines
    _, painted = continue_lines(image, hole, lines)
    assert painted.sum() > 0.2 * hole.sum()
    err = np.abs(_grey(fill_hole(image, hole)) - _grey(truth))[hole]
    err_telea = np.abs(_grey(fill_hole(image, hole, "telea")) - _grey(truth))[hole]
    assert (err > 20).mean() <= 0.025, (err > 20).mean()
    assert (err_telea > 20).mean() >= 3 * (err > 20).mean()


def test_a_grout_line_down_behind_a_leg_crosses_the_grout_and_stops_at_the_skirting():
    """A tiled wall with a leg-sized hole over one vertical grout line, from a few tiles above
    the skirting board down into the floor: the grout line, seen above the hole only, is drawn
    on down across the horizontal grout continued through the hole, and stops at the
    skirting board's edge."""
    truth = room_background(320, 400, seed=3, tiles=True)
    hole = np.zeros((400, 320), bool)
    cv2.ellipse(hole.view(np.uint8), (126, 290), (9, 62), 0, 0, 360, 1, -1)
    image = truth.copy()
    image[hole] = (70, 60, 160)
    filled = fill_hole(image, hole)
    wall = np.zeros_like(hole)
    wall[:300, 123:130] = True                       # the grout line at x 126 and the tiles beside it
    err = np.abs(_grey(filled) - _grey(truth))
    assert (hole & wall).sum() > 300
    assert err[hole & wall].max() <= 20, err[hole & wall].max()
    skirting = np.zeros_like(hole)
    skirting[306:312] = True
    assert err[hole & skirting].max() <= 20, err[hole & skirting].max()


def _filled_1080p_wall(centre, axes, angle):
    """A 1920x1080 tiled wall (grout 3-4 px wide, as a 1080p photo shows it) with an
    ellipse-shaped hole (centre, half axes px, angle deg) painted over: (truth, filled, hole)."""
    truth = room_background(1920, 1080, seed=3, tiles=True)
    hole = np.zeros((1080, 1920), bool)
    cv2.ellipse(hole.view(np.uint8), centre, axes, angle, 0, 360, 1, -1)
    image = truth.copy()
    image[hole] = (70, 60, 160)
    return truth, fill_hole(image, hole), hole


def test_a_1080p_grout_crossing_in_the_hole_is_drawn_at_the_grouts_width():
    """A hole over a grout crossing of a 1080p tiled wall, grout as wide as the strip either
    side of an edge (3 px): the grout is a thin line (its surface read beyond its far edge,
    its strip across its width), not a boundary whose crossing is a structure in front, so the
    crossing is drawn whole, within 20 grey levels of the truth (RESULTS: 48 when the grout
    was read as a surface)."""
    truth, filled, hole = _filled_1080p_wall((808, 462), (22, 22), 0)
    err = np.abs(_grey(filled) - _grey(truth))[hole]
    assert err.max() <= 20, err.max()


def test_a_1080p_grout_line_running_down_to_the_skirting_keeps_its_last_pixels():
    """A hole over a 1080p vertical grout line down to the skirting board: beside the
    skirting's edge, that edge's strip knows only the wall's plain surface, so where the
    wall's repeats explain a pixel with a colour unlike both surfaces of every strip there
    (the grout's last rows), the repeats show (RESULTS: 55 grey levels off otherwise)."""
    truth, filled, hole = _filled_1080p_wall((886, 790), (20, 110), 0)
    err = np.abs(_grey(filled) - _grey(truth))[hole]
    assert err.max() <= 20, err.max()


def test_a_door_frame_stays_in_front_of_the_grout_crossing_it_in_the_hole():
    """Benchmark person 3 on the tiled wall: the hole behind them covers the door frame's
    right side (x 81-85) where the grout line at y 112 meets it. The grout, seen either
    side, is carried across the hole, and the frame, seen above and below, runs on through
    it in front of the grout: the background there within 20 grey levels of the truth (with
    the grout's strip drawn across the frame, 52)."""
    truth, photo, db, settings, prep = _benchmark_person(3)
    crossing = np.zeros(truth.shape[:2], bool)
    crossing[108:117, 78:88] = True
    hole = background_hole(prep.mask, prep.fit.silhouette())
    assert (hole & crossing).sum() > 60
    err = np.abs(_grey(prep.background) - _grey(truth))[hole & crossing]
    assert err.max() <= 20, err.max()


def test_a_grout_lines_chain_not_its_last_slanted_piece_sets_where_it_is_carried_on():
    """LSD breaks a grout line at every crossing and may tilt a short piece by half a
    degree; carried on from that piece alone, the line would land 3 px beside its place
    337 px further down (a 1080p grout line behind a leg). The chain of pieces running the
    same way sets the line; the grout's other edge, 4 px over and oriented the other way by
    LSD, is not one of them."""
    pieces = [(100.0, 0.0, 100.0, 60.0), (100.0, 70.0, 100.0, 130.0), (100.0, 140.0, 100.0, 200.0),
              (100.0, 210.0, 100.4, 254.0)]                      # the last piece, slanted
    other_edge = [(103.8, 254.0, 103.8, 0.0)]
    lines = np.array(pieces + other_edge)
    end = np.array([100.4, 254.0])
    outward = np.array([0.4, 44.0]) / np.hypot(0.4, 44.0)
    point, direction = _chain_line(lines, end, outward)
    x_far = point[0] + direction[0] * (591.0 - point[1]) / direction[1]
    assert abs(x_far - 100.0) <= 0.5, x_far


def test_a_lone_piece_with_no_chain_is_carried_on_along_its_own_line():
    """An end piece (the hole beyond x 500) with only a same-polarity edge 8 px beside its
    line far behind it: no chain through the end's own piece, so the line carried on is that
    piece's own, not a fit that leans towards the other edge."""
    lines = np.array([(440.0, 100.0, 500.0, 100.0), (0.0, 108.0, 100.0, 108.0)])
    point, direction = _chain_line(lines, np.array([500.0, 100.0]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(point, [500.0, 100.0])
    np.testing.assert_allclose(direction, [1.0, 0.0])


def test_grout_is_not_carried_across_a_wide_frame_in_the_hole():
    """A tiled wall (grout every 40 px) behind a door frame 30 px wide, a hole across the
    frame: the grout lines are paired across the hole, but in the stretch between the frame's
    two sides they run behind it, so none of their strip is painted there."""
    rng = np.random.default_rng(0)
    truth = np.full((300, 300, 3), 200.0, np.float32)
    truth[::40] = truth[1::40] = 140.0
    truth[:, ::40] = truth[:, 1::40] = 140.0
    truth[:, 135:165] = (150.0, 110.0, 80.0)
    truth += cv2.GaussianBlur(rng.normal(0, 3, (300, 300)).astype(np.float32), (0, 0), 1.0)[..., None]
    truth = np.clip(truth, 0, 255).astype(np.uint8)
    hole = np.zeros((300, 300), bool)
    cv2.ellipse(hole.view(np.uint8), (150, 150), (45, 30), 0, 0, 360, 1, -1)
    image = truth.copy()
    image[hole] = (70, 60, 160)
    exclude = cv2.dilate(hole.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    lines = detect_lines(image, exclude)
    continued, painted = continue_lines(image, hole, lines)
    inside = np.zeros_like(hole)
    inside[:, 139:161] = True                         # the frame, short of its edges' strips
    err = np.abs(_grey(continued) - _grey(truth))
    assert painted[hole & ~inside].sum() > 100       # the grout is carried either side
    assert (painted & hole & inside & (err > 20)).sum() == 0, (painted & hole & inside & (err > 20)).sum()


def test_the_profiles_median_is_numpys_nanmedian():
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.float64):
        values = (rng.random((4, 50, 3)) * 255).astype(dtype)
        values[rng.random(values.shape) < 0.4] = np.nan
        values[:, 0] = np.nan                                  # a column with no value at all
        with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
            expected = np.nanmedian(values, axis=0)
        np.testing.assert_array_equal(nan_median_first_axis(values), expected)


def test_unknown_fill_is_refused():
    with pytest.raises(ValueError, match="background fill"):
        AugmentSettings(background_fill="smear")
    with pytest.raises(ValueError, match="the hole is"):
        fill_hole(np.zeros((10, 10, 3), np.uint8), np.zeros((5, 5), bool))
