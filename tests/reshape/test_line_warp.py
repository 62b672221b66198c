"""The line-preserving, layered photo warp (issue #26) and the measure that judges it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.sparse as sp

from tests.helpers import SHARED_DATA
from vizcraft.body.detect import detect_person
from vizcraft.body.edit import Body, edit_body
from vizcraft.body.fit import fit_person
from vizcraft.reshape.line_warp import (
    cut_lines,
    detect_lines,
    fill_background,
    line_warp,
    mesh_warp,
    solve_normal_equations,
)
from vizcraft.reshape.photo import warp_person
from vizcraft.reshape.warp import backward_map
from vizcraft.reshape.warp_quality import fill_error, line_change, segment_straightness, warp_closure
from vizcraft.synthetic.humans import make_synthetic_photo, room_background, room_lines

W, H = 320, 400
SLIM = {"weight": -10.0, "waist": -6.0}
DEMO = {"weight": 10.0, "height": 5.0, "waist": -4.0}


def _toy(tiles=False):
    """The room (``tiles``: with a tiled wall) with a grey box "person" between the door
    frame and the shelf, and controls on its sides that narrow it by 8 px a side."""
    bg = room_background(W, H, 0, tiles=tiles)
    mask = np.zeros((H, W), bool)
    mask[120:300, 130:190] = True
    img = bg.copy()
    img[mask] = (90, 110, 160)
    ys = np.linspace(125, 295, 18)
    src = np.r_[np.c_[np.full_like(ys, 130), ys], np.c_[np.full_like(ys, 189), ys]]
    dst = src + np.r_[np.tile([8.0, 0], (18, 1)), np.tile([-8.0, 0], (18, 1))]
    return bg, img, mask, src, dst


def _warped_person(mask, maps):
    return cv2.remap(mask.astype(np.float32), *maps, cv2.INTER_LINEAR) > 0.5


def _worst(results):
    used = [r for r in results if r["deviation"] is not None]
    return max(r["deviation"] for r in used), max(abs(r["slope_deg"]) for r in used), len(used)


@pytest.mark.parametrize("tiles", [False, True])
def test_the_measure_sees_mls_bending_and_the_line_warp_keeps_lines_straight(tiles):
    bg, img, mask, src, dst = _toy(tiles)
    segs = room_lines(W, H, tiles=tiles)
    r = line_warp(img, src, dst, mask, 180.0)
    dev, slope, n = _worst(segment_straightness(r.image, bg, segs, _warped_person(mask, r.maps)))
    assert n > 10 and dev <= 0.5 and slope <= 0.3
    # the MLS warp with no anchors bends the grout lines beside the box by pixels
    maps = backward_map(W, H, src, dst)
    mls = cv2.remap(img, *maps, cv2.INTER_LINEAR)
    dev_mls, _, _ = _worst(segment_straightness(mls, bg, segs, _warped_person(mask, maps)))
    assert dev_mls > 2.0
    # an unmoved background measures straight
    assert _worst(segment_straightness(bg, bg, segs, mask))[0] < 0.05


def test_the_uncovered_background_is_filled_not_smeared():
    bg, img, mask, src, dst = _toy()
    r = line_warp(img, src, dst, mask, 180.0)
    person = _warped_person(mask, r.maps)
    uncovered = mask & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    assert uncovered.sum() > 400
    assert fill_error(r.image, bg, uncovered) <= 6.0
    assert fill_error(r.image, bg, uncovered) < 0.5 * fill_error(img, bg, uncovered)     # no old body left
    # a clean plate is used as it is
    plate = line_warp(img, src, dst, mask, 180.0, background=bg)
    assert fill_error(plate.image, bg, uncovered) < 1.0


@pytest.mark.parametrize("tiles", [False, True])
def test_a_plates_lines_stand_for_the_images_own(tiles):
    # a clip's plate knows the background except a strip through the box: the plate's lines
    # are used where it knows, the image's own detected in the strip, and lines stay straight
    bg, img, mask, src, dst = _toy(tiles)
    segs = room_lines(W, H, tiles=tiles)
    known = np.ones((H, W), bool)
    known[:, 150:170] = False
    plate_lines = detect_lines(bg, ~known)
    r = line_warp(img, src, dst, mask, 180.0, background=bg, background_known=known, background_lines=plate_lines)
    dev, slope, n = _worst(segment_straightness(r.image, bg, segs, _warped_person(mask, r.maps)))
    assert n > 10 and dev <= 0.5 and slope <= 0.3
    own = line_warp(img, src, dst, mask, 180.0, background=bg, background_known=known)
    # the plate's pieces and the strip's own, cut at the strip's edges: as much line as the image's own
    total = lambda ls: float(np.hypot(ls[:, 2] - ls[:, 0], ls[:, 3] - ls[:, 1]).sum())
    assert total(r.lines) == pytest.approx(total(own.lines), rel=0.15)
    # with no lines given, nothing holds the shelf beside the box: the given ones are the ones used
    bare = line_warp(img, src, dst, mask, 180.0, background=bg, background_known=known,
                     background_lines=np.zeros((0, 4), np.float32))
    assert len(bare.lines) < len(r.lines)


def test_cut_lines_cuts_at_the_mask_and_the_box():
    exclude = np.zeros((100, 200), bool)
    exclude[:, 90:110] = True
    lines = np.array([[10, 50, 190, 50],          # crosses the mask: two pieces
                      [10, 20, 80, 20],           # clear of it
                      [150, 5, 150, 95],          # leaves the box at y = 60
                      [10, 90, 60, 90]], float)   # wholly outside the box's columns
    out = cut_lines(lines, exclude, 12.0, box=(0, 0, 170, 60))
    assert len(out) == 4
    assert np.all((out[:, [0, 2]] < 90) | (out[:, [0, 2]] >= 110))
    assert np.all(out[:, [1, 3]] < 60)
    long = out[np.argsort(-(out[:, 2] - out[:, 0]))][0]
    assert long[0] == pytest.approx(10, abs=1) and long[2] == pytest.approx(89, abs=1)
    assert len(cut_lines(lines, exclude, 100.0)) == 0                     # every piece too short


def test_detected_lines_avoid_the_person():
    bg, img, mask, _, _ = _toy(tiles=True)
    lines = detect_lines(img, cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)
    assert len(lines) > 10
    pts = np.concatenate([np.linspace(l[:2], l[2:], 20) for l in lines]).round().astype(int)
    assert not mask[pts[:, 1], pts[:, 0]].any()


def test_bad_input_is_handled():
    bg, img, mask, src, dst = _toy()
    empty = np.zeros_like(mask)
    r = line_warp(img, src, dst, empty, 180.0)                     # no person: nothing moves
    assert np.array_equal(r.image, img)
    assert len(detect_lines(np.full((H, W, 3), 128, np.uint8), mask)) == 0     # a blank wall
    mx, my = mesh_warp((H, W), src, dst, np.zeros((0, 4)), mask)   # no lines: still warps
    assert np.abs(mx[200, 125:135] - np.arange(125, 135)).max() > 2
    mx, my = mesh_warp((H, W), src[:0], dst[:0], np.zeros((0, 4)), mask)      # no controls
    assert np.array_equal(mx, np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H))[0])
    with pytest.raises(ValueError):
        mesh_warp((H, W), src, dst[:-1], np.zeros((0, 4)), mask)
    with pytest.raises(ValueError):
        warp_person(img, None, None, mask, kind="wobbly")
    assert np.array_equal(fill_background(img, empty, np.zeros((0, 4))), img)


def test_the_banded_solve_is_the_least_squares_solution():
    # a grid's similarity-like rows, numbered row by row: A^T A is a band matrix
    rng = np.random.default_rng(3)
    n, width = 120, 8
    rows = [np.eye(n)[i] - np.eye(n)[j] for i in range(n) for j in (i + 1, i + width) if j < n]
    A = np.vstack(rows + [0.1 * np.eye(n)])
    b = rng.normal(size=len(A))
    x = solve_normal_equations(sp.csr_matrix(A), b)
    assert np.abs(x - np.linalg.lstsq(A, b, rcond=None)[0]).max() < 1e-9
    # rows that leave the unknowns free (no pull to rest): said, not a solution of noise
    with pytest.raises(np.linalg.LinAlgError):
        solve_normal_equations(sp.csr_matrix(np.vstack(rows)), b[:len(rows)])


# -- the synthetic room, fitted with the detector --------------------------------------------
@pytest.fixture(scope="module")
def room():
    photo = make_synthetic_photo()
    obs = detect_person(photo.image)
    return photo, obs, fit_person(obs)


@pytest.mark.parametrize("edit", [DEMO, SLIM], ids=["demo", "slim"])
def test_room_lines_stay_straight_up_to_the_person(room, edit, record_property):
    photo, obs, fit = room
    truth = room_background(*photo.image.shape[1::-1], 0)
    segs = room_lines(*photo.image.shape[1::-1])
    coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
    figures = {}
    for kind in ("lines", "affine"):
        w = warp_person(photo.image, fit, coeffs, obs.mask, kind)
        person = _warped_person(photo.mask, w.maps)
        uncovered = photo.mask & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
        figures[kind] = (*_worst(segment_straightness(w.image, truth, segs, person)),
                         fill_error(w.image, truth, uncovered))
    record_property("run_summary", f"room {edit}: lines dev/slope/segments/fill {figures['lines']}, "
                    f"MLS {figures['affine']}")
    dev, slope, n, fill = figures["lines"]
    assert n >= 10 and dev <= 0.5 and slope <= 0.3 and fill <= 6.0
    assert figures["affine"][0] > 2.0           # MLS bends them: the measure sees it


@pytest.mark.parametrize("edit", [DEMO, SLIM], ids=["demo", "slim"])
def test_closure_is_no_lower_than_mls(room, edit):
    photo, obs, fit = room
    coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
    truth = edit_body(photo.body, edit).body
    c = {kind: warp_closure(photo.body, truth, photo.rotvecs, np.zeros(3), photo.camera, photo.image,
                            photo.mask, fit, coeffs, obs.mask, kind) for kind in ("lines", "affine")}
    assert c["lines"] >= c["affine"]


def test_a_plank_line_beside_a_foot_stays_straight_at_high_resolution(record_property):
    """The room at 1280x1600, fitted with the detector, at the demo edit: the floor's plank
    lines (5 px thick here) stay straight beside the feet, within 0.5 px. The layer's margin
    must not carry a line the person cuts by the height edit's displacement: the line is left
    out as wide as LSD, at its reduced scale, places its edges; the detector's mask reaches
    past the true outline, so its rim pixels that look like the background give way too; and
    the margin lays nothing over the line's own place (RESULTS: 2.72 px without these)."""
    width, height = 1280, 1600
    truth = room_background(width, height, 0)
    photo = make_synthetic_photo(width=width, height=height, background=truth)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    coeffs = edit_body(Body(fit.coefficients), DEMO).body.coefficients
    w = warp_person(photo.image, fit, coeffs, obs.mask, "lines")
    dev, slope, n = _worst(segment_straightness(w.image, truth, room_lines(width, height),
                                                _warped_person(photo.mask, w.maps)))
    record_property("run_summary", f"room 1280x1600, demo: lines dev/slope/segments {dev, slope, n}")
    assert n >= 6 and dev <= 0.5 and slope <= 0.3, (dev, slope, n)


def test_the_persons_own_edge_is_not_cut_where_a_line_runs_behind_it():
    """The room at 1920x1080 at the demo edit: where the skirting board (white) runs behind the
    legs, the legs' own anti-aliased edge stays the person's: only the rim pixels that look
    like the background give way to a cut line, so no skirting-white pixel shows inside the
    warped person eroded by a pixel (RESULTS: 32, a notch 2-3 px into each leg, when every rim
    pixel under a cut line gives way)."""
    photo = make_synthetic_photo(width=1920, height=1080)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    coeffs = edit_body(Body(fit.coefficients), DEMO).body.coefficients
    w = warp_person(photo.image, fit, coeffs, obs.mask, "lines")
    person = cv2.erode(_warped_person(photo.mask, w.maps).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    white = cv2.cvtColor(w.image, cv2.COLOR_RGB2GRAY) > 200            # the skirting board; trousers are ~100
    skirting = np.zeros_like(white)
    skirting[int(1080 * 0.78) - 1080 // 60:int(1080 * 0.78)] = True    # synthetic.humans' room layout
    assert (person & skirting).sum() > 500                             # the legs cross it
    assert (person & white & skirting).sum() <= 8, (person & white & skirting).sum()


@pytest.mark.parametrize("edit, size", [(DEMO, (W, H)), (SLIM, (640, 800))], ids=["demo", "slim"])
def test_tiled_wall_lines_stay_straight_and_closure_holds(edit, size, record_property):
    """The tiled wall, fitted with the detector: every grout line straight up to the person,
    and the person's outline as close to the edited body as MLS puts it (the grout lines the
    person cuts are not held by the mesh: the layer shows none of them). The slimming edit at
    the benchmark's size (benchmarks/warp_lines.py); at 320x400 a grout line that runs behind
    the shelf's end is not known to go on there, and the wall stands in for it."""
    width, height = size
    truth = room_background(width, height, 0, tiles=True)
    photo = make_synthetic_photo(width=width, height=height, background=truth)
    obs = detect_person(photo.image)
    fit = fit_person(obs)
    coeffs = edit_body(Body(fit.coefficients), edit).body.coefficients
    edited = edit_body(photo.body, edit).body
    figures = {}
    for kind in ("lines", "affine"):
        w = warp_person(photo.image, fit, coeffs, obs.mask, kind)
        dev, slope, n = _worst(segment_straightness(w.image, truth, room_lines(width, height, tiles=True),
                                                    _warped_person(photo.mask, w.maps)))
        figures[kind] = (dev, slope, n, warp_closure(photo.body, edited, photo.rotvecs, np.zeros(3), photo.camera,
                                                     photo.image, photo.mask, fit, coeffs, obs.mask, kind))
    record_property("run_summary", f"tiled wall {width}x{height}, {edit}: lines dev/slope/segments/closure "
                    f"{figures['lines']}, MLS {figures['affine']}")
    dev, slope, n, closure = figures["lines"]
    assert n >= 20 and dev <= 0.5 and slope <= 0.3
    assert closure >= figures["affine"][3]


def test_line_change_sees_the_bent_lines_beside_the_person():
    """The real-photo measure on the toy, where the truth is known: the MLS warp bends the
    grout lines beside the box by pixels, the line warp leaves them."""
    _, img, mask, src, dst = _toy(tiles=True)
    r = line_warp(img, src, dst, mask, 180.0)
    maps = backward_map(W, H, src, dst)
    mls = cv2.remap(img, *maps, cv2.INTER_LINEAR)
    after = _warped_person(mask, r.maps) | _warped_person(mask, maps)
    lines, bent = line_change(img, r.image, mask, after, 180.0), line_change(img, mls, mask, after, 180.0)
    assert lines["segments"] == bent["segments"] >= 10
    assert lines["median_px"] <= 0.1 and lines["p90_px"] <= 0.5
    # MLS moves the grout beside the box by pixels (those above and below it hardly)
    assert bent["p90_px"] > 2.0 and bent["median_px"] > 3 * lines["median_px"]
    assert line_change(img, img, mask, mask, 180.0)["p90_px"] < 0.05
    with pytest.raises(ValueError):
        line_change(img, img, np.zeros_like(mask), np.zeros_like(mask), 180.0)


REAL_PHOTO = SHARED_DATA / "images" / "mmpose_testdata" / "coco" / "000000000785.jpg"      # a skier, poles and skis


@pytest.mark.shared
@pytest.mark.skipif(not REAL_PHOTO.exists(), reason=f"shared photo not found at {REAL_PHOTO}")
def test_real_photo_lines_beside_the_person_stay_where_they_were(record_property):
    """issue #26 on a real photo at the demo edit: the LSD segments within 10 % of the person's
    height of them move by a median <= 0.5 px with the line warp; MLS moves them more."""
    image = np.ascontiguousarray(cv2.imread(str(REAL_PHOTO))[..., ::-1])
    obs = detect_person(image, None, REAL_PHOTO.name)
    fit = fit_person(obs)
    coeffs = edit_body(Body(fit.coefficients), DEMO).body.coefficients
    person = fit.silhouette() if obs.mask is None else obs.mask | fit.silhouette()
    warps = {kind: warp_person(image, fit, coeffs, obs.mask, kind) for kind in ("lines", "affine")}
    after = np.zeros_like(person)
    for w in warps.values():
        after |= _warped_person(person, w.maps)
    lc = {kind: line_change(image, w.image, person, after, fit.height_px) for kind, w in warps.items()}
    record_property("run_summary", f"{REAL_PHOTO.name}: " + ", ".join(
        f"{k} median {v['median_px']} p90 {v['p90_px']} px over {v['segments']} segments" for k, v in lc.items()))
    assert lc["lines"]["segments"] >= 5
    assert lc["lines"]["median_px"] <= 0.5
    assert lc["affine"]["median_px"] > 2 * lc["lines"]["median_px"] + 0.2


def test_background_beside_a_loose_mask_is_kept_and_the_persons_rim_goes():
    # a small dark object two pixels beside the person and the person's blurred rim just
    # outside the mask: the object stays exactly as it was, the rim is replaced
    bg, img, mask, src, dst = _toy()
    bg, img = bg.copy(), img.copy()
    bg[200:205, 192:195] = img[200:205, 192:195] = (40, 60, 90)
    img[120:300, 190] = ((img[120:300, 189].astype(int) + bg[120:300, 190]) // 2).astype(np.uint8)
    r = line_warp(img, src, dst, mask, 180.0)
    assert np.array_equal(r.image[200:205, 192:195], img[200:205, 192:195])
    rim = r.image[140:280, 190].astype(float)
    assert np.abs(rim - bg[140:280, 190]).mean() < 6.0
    assert np.abs(rim - img[140:280, 190]).mean() > 15.0


def test_a_line_hidden_with_a_structure_in_front_of_it_stops_at_that_structure():
    # a grout line runs behind a door frame; a hole hides where they cross: the frame is
    # continued through the hole and the grout line stops at its edges, as it does where seen
    img = np.full((120, 160, 3), 185, np.uint8)
    img[58:61, :] = 138                                   # grout line
    img[:, 70:84] = 110                                   # the frame, in front of it
    hole = np.zeros((120, 160), bool)
    hole[40:80, 55:100] = True
    lines = detect_lines(img, hole)
    truth = img.copy()
    damaged = img.copy()
    damaged[hole] = (200, 150, 100)
    out = fill_background(damaged, hole, lines)
    frame = np.s_[56:63, 72:82]
    assert np.abs(out[frame].astype(int) - truth[frame]).mean() < 6.0
    grout = np.s_[58:61, 56:68]                           # still drawn on where it shows, up to the frame
    assert np.abs(out[grout].astype(int) - truth[grout]).mean() < 10.0


def _tiled_hole_fill(rows, cols):
    truth = room_background(640, 800, 0, tiles=True)
    hole = np.zeros(truth.shape[:2], bool)
    hole[rows, cols] = True
    damaged = truth.copy()
    damaged[hole] = (200, 150, 100)
    out = fill_background(damaged, hole, detect_lines(truth, hole))
    return (np.abs(out.astype(int) - truth).max(2) > 20)[hole].mean(), fill_error(out, truth, hole)


def test_a_line_continued_into_a_hole_does_not_smear_its_colour_into_the_surface_beside_it(record_property):
    # a hole over the tiled wall where the shelf's end sits on a grout line: the grout line is
    # continued, and the wall above it is filled from the wall, not from the grout's grey
    off, mae = _tiled_hole_fill(slice(220, 330), slice(330, 420))
    record_property("run_summary", f"hole over the shelf's end: {100 * off:.2f} % over 20 grey levels, "
                                   f"mean error {mae:.2f}")
    assert off < 0.05 and mae < 4.5
