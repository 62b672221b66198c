"""Reshaping photos: the MLS warp, fitting a synthetic person, the warp's effect, the CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.detect import DetectionError, detect_person, keypoints_from_coco
from vizcraft.body.edit import Body, edit_body, load_pose
from vizcraft.body.model import KEYPOINTS, body_model
from vizcraft.cli import app
from vizcraft.render.human import render_body
from vizcraft.reshape.photo import feet_aligned, reshape_photo
from vizcraft.reshape.warp import (
    MIN_JACOBIAN,
    MLS_KINDS,
    backward_map,
    map_jacobian_det,
    mls_deform,
    unfold,
    warp_image,
)
from vizcraft.synthetic.humans import make_group_photo, make_synthetic_photo, pose_body

EDIT = {"weight": 10.0, "height": 5.0, "waist": -4.0}


# -- MLS ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", MLS_KINDS)
def test_mls_interpolates_controls(kind):
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 500, (30, 2))
    q = p + rng.normal(0, 8, p.shape)
    assert np.abs(mls_deform(p, p, q, kind) - q).max() < 1e-2


def test_affine_mls_reproduces_a_global_affine_map():
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 400, (25, 2))
    A, b = np.array([[1.1, 0.2], [-0.1, 0.95]]), np.array([5.0, -3.0])
    v = rng.uniform(0, 400, (500, 2))
    assert np.abs(mls_deform(v, p, p @ A.T + b, "affine") - (v @ A.T + b)).max() < 1e-2


@pytest.mark.parametrize("kind", MLS_KINDS)
def test_mls_in_blocks_of_points_matches_one_block(kind):
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 400, (50, 2))
    q = p + rng.normal(0, 6, p.shape)
    # 64-point blocks (the least): the controls themselves, exact, fall in the last ones
    v = np.r_[rng.uniform(0, 400, (300, 2)), p]
    blocks = mls_deform(v, p, q, kind, block_pairs=1)
    assert np.abs(blocks - mls_deform(v, p, q, kind, block_pairs=0)).max() < 1e-2     # float32 rounding
    assert np.abs(blocks[300:] - q).max() < 1e-2


@pytest.mark.parametrize("kind", ["similarity", "rigid"])
def test_similarity_and_rigid_reproduce_a_rotation(kind):
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 300, (20, 2))
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s], [s, c]])
    v = rng.uniform(0, 300, (200, 2))
    assert np.abs(mls_deform(v, p, p @ R.T, kind) - v @ R.T).max() < 1e-2


def test_identity_warp_leaves_the_image_unchanged():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (300, 420, 3), dtype=np.uint8)
    pts = rng.uniform(50, 250, (80, 2))
    anchors = rng.uniform(0, 300, (20, 2))
    for kind in MLS_KINDS:
        assert np.array_equal(warp_image(img, pts, pts, kind, anchors=anchors), img)


def test_border_is_pinned():
    w, h = 320, 240
    src = np.array([[160.0, 120.0], [180.0, 120.0]])
    map_x, map_y = backward_map(w, h, src, src + [[-15, 0], [15, 0]])
    border = np.r_[map_x[0] - np.arange(w), map_x[-1] - np.arange(w)]
    assert np.abs(border).max() < 1.0          # the frame stays put within a pixel
    assert np.abs(map_x[120, 150:190] - np.arange(150, 190)).max() > 3   # the middle moves


def test_outlines_moved_past_each_other_do_not_fold_the_image():
    """Two legs 30 px wide, 20 px apart, each widened by 20 px (an extreme edit): their
    inner edges pass each other. The MLS field alone mirrors the image between them (a
    ghost of a leg in the gap); the map :func:`backward_map` returns does not."""
    w, h = 320, 240
    ys = np.linspace(40, 200, 17)

    def edge(x):
        return np.c_[np.full_like(ys, x), ys]

    src = np.r_[edge(120), edge(150), edge(170), edge(200)]
    dst = np.r_[edge(115), edge(165), edge(155), edge(205)]
    step = 8
    gx, gy = np.meshgrid((np.arange(w // step) + 0.5) * step - 0.5, (np.arange(h // step) + 0.5) * step - 0.5)
    grid = np.c_[gx.ravel(), gy.ravel()]
    raw = (mls_deform(grid, dst, src) - grid).reshape(h // step, w // step, 2)
    assert map_jacobian_det(raw, step, step).min() < 0          # the field alone folds
    map_x, map_y = backward_map(w, h, src, dst, grid_step=step)
    disp = np.stack([map_x - np.arange(w), map_y - np.arange(h)[:, None]], -1)
    assert map_jacobian_det(disp).min() > 0.5 * MIN_JACOBIAN   # no pixel mirrors the input
    # the legs' outer sides still move outwards (output pixels there show what was inside)
    assert map_x[120, 110] - 110 > 3 and map_x[120, 210] - 210 < -3


def test_a_map_without_folds_is_not_smoothed():
    rng = np.random.default_rng(4)
    disp = cv2.GaussianBlur(rng.normal(0, 2, (30, 40, 2)).astype(np.float32), (0, 0), 3)
    assert unfold(disp, 8, 8) is disp


# -- fitting and warping a synthetic person -------------------------------------------------
@pytest.fixture(scope="module")
def photo():
    return make_synthetic_photo()


@pytest.fixture(scope="module")
def reshaped(photo):
    return reshape_photo(photo.image, EDIT)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_fit_to_synthetic_photo(photo, reshaped, record_property):
    fit = reshaped.fit
    iou = _iou(fit.silhouette(), photo.mask)
    err = np.linalg.norm(fit.keypoints_2d[:17] - photo.keypoints_2d[:17], axis=1) / photo.height_px
    record_property("run_summary", f"synthetic photo fit: silhouette IoU {iou:.3f}, joint error "
                    f"mean {100 * err.mean():.2f} % / max {100 * err.max():.2f} % of body height, "
                    f"{fit.seconds:.1f} s")
    assert reshaped.observation.source == "mediapipe"     # the detector, not the renderer's mask
    assert iou >= 0.9
    assert err.mean() <= 0.03


def test_a_person_cut_by_the_image_edge_is_fitted_beyond_it(photo, record_property):
    # the right third of the person outside the image: the mask's contour along the edge is
    # no outline of the body, which goes on beyond it (counted as one, it squeezed the body
    # into the frame: IoU 0.926)
    from vizcraft.body.detect import detect_person
    from vizcraft.body.fit import fit_person

    xs = np.nonzero(photo.mask)[1]
    x1 = int(xs.max() - 0.35 * (xs.max() - xs.min()))
    image, mask = photo.image[:, :x1].copy(), photo.mask[:, :x1]
    fit = fit_person(detect_person(image, None, "cut.png"))
    iou = _iou(fit.silhouette(), mask)
    record_property("run_summary", f"person cut by the image edge: silhouette IoU {iou:.3f}")
    assert iou >= 0.95


def test_warp_closes_the_gap_to_the_edited_body(photo, reshaped, record_property):
    """Symmetric difference between the person's silhouette and the rendered silhouette of
    the truly edited body, before and after warping, shrinks by at least 70 %."""
    truth = edit_body(photo.body, EDIT)
    v_src, _ = pose_body(photo.body, photo.rotvecs)
    v_dst = feet_aligned(v_src, pose_body(truth.body, photo.rotvecs)[0])
    target = render_body(v_dst, body_model().faces, np.full((len(v_dst), 3), 0.5),
                         photo.camera, photo.image).mask
    map_x, map_y = reshaped.maps
    warped = cv2.remap(photo.mask.astype(np.uint8) * 255, map_x, map_y, cv2.INTER_LINEAR) > 127
    before, after = (photo.mask ^ target).sum(), (warped ^ target).sum()
    record_property("run_summary", f"warp: symmetric difference {before} px -> {after} px "
                    f"({100 * (1 - after / before):.1f} % closed)")
    assert after <= 0.3 * before
    # the background far from the person is untouched
    far = cv2.distanceTransform((~photo.mask).astype(np.uint8), cv2.DIST_L2, 5) > 0.15 * photo.height_px
    diff = np.abs(reshaped.image.astype(int) - photo.image.astype(int)).max(-1)
    assert np.percentile(diff[far], 99) <= 8


def test_the_warp_closes_the_gap_to_the_fitted_bodys_own_edit(photo, reshaped):
    """What one camera can know: the fitted body's silhouette, warped, lands on the fitted
    body's own edit (at least 70 % of the gap closed); no warp closes nothing."""
    from vizcraft.reshape.warp_quality import own_edit_closure

    edited = reshaped.edit.body.coefficients         # the edit the warp was made for
    assert own_edit_closure(reshaped.fit, edited, reshaped.maps) >= 0.7
    h, w = photo.mask.shape
    identity = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    assert own_edit_closure(reshaped.fit, edited, tuple(identity)) == 0.0


def test_identity_edit_through_the_full_path(photo, reshaped):
    same = reshape_photo(photo.image, {}, observation=reshaped.observation)
    assert np.array_equal(same.image, photo.image)


# -- detection inputs -----------------------------------------------------------------------
def test_no_person_is_a_clear_error():
    blank = np.full((240, 320, 3), 200, np.uint8)
    with pytest.raises(DetectionError, match="empty.png: no person found"):
        detect_person(blank, name="empty.png")


def test_user_keypoints_file(tmp_path, photo):
    kp = photo.keypoints_2d[:17]
    data = {"images": [{"id": 1, "file_name": "p.png"}],
            "categories": [{"keypoints": list(KEYPOINTS[:17])}],
            "annotations": [{"image_id": 1, "bbox": [0, 0, 10, 10],
                             "keypoints": np.c_[kp, np.full(17, 2)].ravel().tolist()}]}
    (tmp_path / "k.json").write_text(json.dumps(data))
    obs = keypoints_from_coco(tmp_path / "k.json", "p.png", image_size=(640, 800))
    assert np.allclose(obs.keypoints[:17], kp) and obs.confidence[:17].min() == 1
    with pytest.raises(DetectionError, match="no image 'q.png'"):
        keypoints_from_coco(tmp_path / "k.json", "q.png")


# -- CLI ------------------------------------------------------------------------------------
def test_cli_reshape_photo(tmp_path, photo):
    src = tmp_path / "person.png"
    cv2.imwrite(str(src), photo.image[..., ::-1])
    before = src.read_bytes()
    runner = CliRunner()
    res = runner.invoke(app, ["reshape", str(src), "--weight", "+8kg", "--waist", "-3cm",
                              "-o", str(tmp_path / "out.jpg"), "--debug-dir", str(tmp_path / "dbg"), "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["version"] == 1 and report["after"]["weight"] - report["before"]["weight"] == pytest.approx(8, abs=1)
    assert report["warnings"] == [] and report["side_effects"] == {}     # a plausible fit and edit
    out = cv2.imread(str(tmp_path / "out.jpg"))
    assert out.shape == photo.image.shape
    assert np.abs(out.astype(int) - photo.image[..., ::-1].astype(int)).max() > 30
    for name in ("mask.png", "keypoints.png", "fit_overlay.png", "controls.png", "report.json", "body.json",
                 "body_edited.json"):
        assert (tmp_path / "dbg" / name).is_file()
    # the fitted and the edited body, in the photo's pose, for `body export --from`
    fitted, edited = Body.load(tmp_path / "dbg" / "body.json"), Body.load(tmp_path / "dbg" / "body_edited.json")
    assert edited.measure()["weight"] - fitted.measure()["weight"] == pytest.approx(8, abs=1)
    rotvecs, translation = load_pose(tmp_path / "dbg" / "body.json")
    assert np.abs(rotvecs).max() > 0.05 and np.array_equal(rotvecs, load_pose(tmp_path / "dbg" / "body_edited.json")[0])
    res = runner.invoke(app, ["body", "export", "--from", str(tmp_path / "dbg"), "-o", str(tmp_path / "fit.glb"), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["pose"] == "posed", res.output
    assert src.read_bytes() == before
    # never overwrite the input; bad flags and files are clear errors
    res = runner.invoke(app, ["reshape", str(src), "--weight", "+8kg", "-o", str(src)])
    assert res.exit_code == 2 and "overwrite" in res.output
    res = runner.invoke(app, ["reshape", str(src), "--weight", "+8cm", "-o", str(tmp_path / "x.jpg")])
    assert res.exit_code == 2 and "not a kg unit" in res.output
    (tmp_path / "junk.png").write_bytes(b"not an image")
    res = runner.invoke(app, ["reshape", str(tmp_path / "junk.png"), "-o", str(tmp_path / "y.jpg")])
    assert res.exit_code == 1 and "junk.png: cannot read the image" in res.output
    # a photo cut short (OpenCV would decode it, its missing rows grey) is refused by name
    jpeg = cv2.imencode(".jpg", photo.image[..., ::-1])[1].tobytes()
    (tmp_path / "cut.jpg").write_bytes(jpeg[: len(jpeg) // 2])
    for command in (["reshape", str(tmp_path / "cut.jpg"), "--weight", "+8kg", "-o", str(tmp_path / "z.jpg")],
                    ["people", str(tmp_path / "cut.jpg")]):
        res = runner.invoke(app, command)
        assert res.exit_code == 1 and "cut.jpg: the image file is damaged or cut short" in res.output, command
    assert not (tmp_path / "z.jpg").exists()


def test_cli_body_edit_and_measure(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["body", "edit", "--weight", "+10kg", "--height", "+5cm", "--waist", "-4cm",
                              "--lock", "hips", "-o", str(tmp_path / "b.ply"),
                              "--save-params", str(tmp_path / "b.json"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    for a, d in {"weight": 10, "height": 5, "waist": -4, "hips": 0}.items():
        assert r["after"][a] - r["before"][a] == pytest.approx(d, abs=1)
    res = runner.invoke(app, ["body", "measure", str(tmp_path / "b.ply"), "--json"])
    m = json.loads(res.stdout)["measurements"]
    assert m["weight"] == pytest.approx(r["after"]["weight"], abs=0.05)
    res = runner.invoke(app, ["body", "measure", str(tmp_path / "b.json"), "--json"])
    assert json.loads(res.stdout)["measurements"]["muscle"] == pytest.approx(r["after"]["muscle"], abs=0.01)
    # the same command twice gives the same mesh
    runner.invoke(app, ["body", "edit", "--weight", "+10kg", "--height", "+5cm", "--waist", "-4cm",
                        "--lock", "hips", "-o", str(tmp_path / "c.ply")])
    assert (tmp_path / "b.ply").read_bytes() == (tmp_path / "c.ply").read_bytes()
    res = runner.invoke(app, ["body", "edit", "--weight", "+1kg", "--lock", "weight", "-o", str(tmp_path / "d.ply")])
    assert res.exit_code == 2 and "both edited and locked" in res.output


def test_cli_heavier_with_a_slimmer_waist_stays_a_real_body(tmp_path):
    """The suggested locks of "+8 kg, -3 cm waist" hold the height only (the chest and hips
    carry the weight); holding them too is the user's choice, and the CLI says the result is
    out of the range of real bodies."""
    runner = CliRunner()
    res = runner.invoke(app, ["body", "edit", "--weight", "+8kg", "--waist", "-3cm", "--suggested-locks",
                              "-o", str(tmp_path / "a.ply"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["locks"] == ["height"] and r["sigma"] <= 3
    assert r["after"]["chest"] > r["before"]["chest"] + 1 and r["after"]["hips"] > r["before"]["hips"] + 1
    res = runner.invoke(app, ["body", "edit", "--weight", "+15kg", "--waist", "-8cm", "--lock", "chest",
                              "--lock", "hips", "--lock", "height", "-o", str(tmp_path / "b.ply")])
    assert res.exit_code == 0, res.output
    assert "outside the range of real bodies" in res.output


def test_a_box_round_part_of_the_person_is_widened_to_all_of_them():
    """A people box round the upper body only (as OpenCV's pedestrian detector gave on the
    first frame of romp_sample_video2.mp4, whose legs the fit then missed): the crop grows
    where the person's mask runs into its edge, so the legs are found too."""
    from vizcraft.body.detect import KEYPOINTS
    from vizcraft.synthetic.humans import make_synthetic_photo

    photo = make_synthetic_photo(width=480, height=600)
    ys, xs = np.nonzero(photo.mask)
    top = (int(xs.min()), int(ys.min()), int(np.ptp(xs)), int(0.4 * np.ptp(ys)))
    obs = detect_person(photo.image, top, name="upper.png")
    assert _iou(obs.mask, photo.mask) > 0.85
    ankles = [KEYPOINTS.index(k) for k in ("left_ankle", "right_ankle")]
    assert (obs.confidence[ankles] > 0.5).all()
    assert np.abs(obs.keypoints[ankles] - photo.keypoints_2d[ankles]).max() < 0.03 * np.ptp(ys)


def test_several_people_largest_by_default_or_chosen():
    from vizcraft.synthetic.humans import make_group_photo

    image, masks = make_group_photo()
    obs = detect_person(image, name="group.png")
    assert any("2 people seen" in n and "group.png" in n for n in obs.notices)
    assert _iou(obs.mask, masks[0]) > 0.8          # the larger (nearer) person
    other = detect_person(image, 1, name="group.png")
    assert _iou(other.mask, masks[1]) > 0.8
    x, y, w, h = (int(v) for v in other.box)
    boxed = detect_person(image, (x, y, w, h), name="group.png")
    assert _iou(boxed.mask, masks[1]) > 0.8 and not boxed.notices
    # a video follows its person: the one overlapping where it was in the frame before
    ys, xs = np.nonzero(masks[1])
    followed = detect_person(image, name="group.png", near=(xs.min() + 5, ys.min() + 10, np.ptp(xs), np.ptp(ys)))
    assert _iou(followed.mask, masks[1]) > 0.8 and not followed.notices
    with pytest.raises(DetectionError, match="--person 5"):
        detect_person(image, 5, name="group.png")
    # a box round nobody is an error, not whoever the whole image shows
    with pytest.raises(DetectionError, match="group.png: nobody in the --person box x,y,w,h=0,0,12,12"):
        detect_person(image, (0, 0, 12, 12), name="group.png")


def test_two_people_of_a_photo_each_get_their_own_edit(tmp_path):
    image, masks = make_group_photo()
    src = tmp_path / "group.png"
    cv2.imwrite(str(src), image[..., ::-1])
    res = CliRunner().invoke(app, ["reshape", str(src), "--edit", "0:weight=+12kg", "--edit", "1:height=+8cm",
                                   "-o", str(tmp_path / "out.png"), "--json"])
    assert res.exit_code == 0, res.output
    people = json.loads(res.stdout)["people"]
    assert [p["person"] for p in people] == [0, 1]
    weight, height = people[0], people[1]
    assert weight["after"]["weight"] - weight["before"]["weight"] == pytest.approx(12, abs=1)
    assert height["after"]["height"] - height["before"]["height"] == pytest.approx(8, abs=1)
    out = cv2.imread(str(tmp_path / "out.png"))[..., ::-1]
    changed = np.abs(out.astype(int) - image.astype(int)).max(-1) > 30
    near = [cv2.dilate(m.astype(np.uint8), np.ones((41, 41), np.uint8)) > 0 for m in masks]
    # each person changed where they stand, nothing far from both
    assert all((changed & n).sum() > 200 for n in near), [(changed & n).sum() for n in near]
    assert (changed & ~(near[0] | near[1])).mean() < 1e-4
    res = CliRunner().invoke(app, ["reshape", str(src), "--edit", "0:weight=+1kg", "--edit", "0:height=+1cm",
                                   "-o", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "edited twice" in res.output
    res = CliRunner().invoke(app, ["reshape", str(src), "--edit", "0:wait=+1kg", "-o", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "not ATTR=VALUE" in " ".join(res.output.split())
    res = CliRunner().invoke(app, ["reshape", str(src), "--edit", "0:weight=lots", "-o", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "--edit '0:weight=lots'" in " ".join(res.output.split())
    assert not (tmp_path / "x.png").exists()
