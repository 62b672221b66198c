"""augment on synthetic people with known bodies: generated images against direct renderings
of the varied body, exact labels, identity, skipping, and the command end to end."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from vizcraft.augment import mesh2d
from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import (LIMBS, AugmentSettings, Variation, choose_variation, free_limbs,
                                        invert_backward_map, prepare_person, synthesize)
from vizcraft.body.edit import Body
from vizcraft.body.model import KEYPOINTS, POSE_JOINTS
from vizcraft.body.shape_space import shape_space
from vizcraft.synthetic.humans import (make_synthetic_photo, render_person, standing_pose,
                                      write_annotated_set)

J = {n: i for i, n in enumerate(POSE_JOINTS)}


def _iou(a, b):
    return float((a & b).sum() / max(1, (a | b).sum()))


def _database() -> PoseDatabase:
    """A small database of body-relative poses near the standing poses: arms and legs swung."""
    poses = []
    for k in range(8):
        r = standing_pose(0).copy()
        r[J["upperarm01.L"]] = [0.15 * (k % 3) - 0.15, 0, -0.25 + 0.2 + 0.12 * k]
        r[J["lowerarm01.L"]] = [-0.2 - 0.1 * (k % 2), 0, 0]
        r[J["upperleg01.R"]] = [0.06 - 0.08 * (k % 4), 0, -0.05 - 0.04 * (k % 3)]
        r[J["lowerleg01.R"]] = [0.1 * (k % 3), 0, 0]
        poses.append(r)
    return PoseDatabase(np.array(poses), [f"made#{k}" for k in range(8)], np.zeros(8))


@pytest.fixture(scope="module")
def person():
    """A known person (true mask and joints given, as annotations would) and its preparation."""
    photo = make_synthetic_photo(pose_variant=0, width=400, height=500, seed=3)
    conf = np.zeros(23)
    conf[:17] = 1.0
    db = _database()
    settings = AugmentSettings(shape_sigma=1.0, pose_radius_mm=120.0)
    prep = prepare_person(photo.image, photo.keypoints_2d, conf, photo.mask, db, settings)
    return photo, prep, db, settings


def _direct(photo, var: Variation):
    """The varied body rendered directly: the true body plus the same PCA offset, in the true
    pose with the moved limbs taking the variation's rotations."""
    sp = shape_space()
    body = Body(photo.body.coefficients + (var.shape_offset * sp.stdev) @ sp.directions)
    rot = photo.rotvecs.copy()
    for limb in var.moved_limbs:
        for joint in LIMBS[limb][0]:
            rot[J[joint]] = var.rotvecs[J[joint]]
    r, _, kps = render_person(body, rot, photo.camera, np.zeros_like(photo.image))
    return r.mask, photo.camera.project(kps)[:17]


def _direct_fitted(prep, var: Variation):
    """The varied body as the pipeline sees it - the fitted body plus the offset in the new
    pose - rendered directly through the fitted camera: mask and projected COCO joints."""
    import torch

    from vizcraft.body.fit import silhouette_of
    from vizcraft.body.model import body_model
    from vizcraft.reshape.photo import feet_aligned

    sp, bm, fit = shape_space(), body_model(), prep.fit
    rot = torch.as_tensor(var.rotvecs)[None]
    base = bm.forward(torch.as_tensor(fit.coefficients)[None], rot)
    out = bm.forward(sp.coefficients(fit.lam + var.shape_offset * sp.stdev), rot)
    v = out["vertices"][0].numpy()
    lift = feet_aligned(base["vertices"][0].numpy(), v) - v
    return (silhouette_of(v + lift[0], fit.camera, fit.image_size),
            fit.camera.project(out["keypoints"][0].numpy()[:17] + lift[0]))


def _check_faithful(photo, prep, sample, var, ious_true: list):
    """Against the fitted varied body (the synthesis itself): IoU >= 0.85, joints within 3 %
    of the height; against the true body with the same change: collected for a mean."""
    mask, joints = _direct_fitted(prep, var)
    emitted = sample.map_points(photo.keypoints_2d[:17])
    assert _iou(sample.mask, mask) >= 0.85
    assert np.linalg.norm(emitted - joints, axis=1).mean() / photo.height_px <= 0.03
    mask_t, joints_t = _direct(photo, var)
    ious_true.append(_iou(sample.mask, mask_t))
    assert np.linalg.norm(emitted - joints_t, axis=1).mean() / photo.height_px <= 0.03


def test_identity_variation_reproduces_the_input(person):
    photo, prep, _, _ = person
    var = Variation(np.zeros(shape_space().n_components), prep.fit.rotvecs.copy())
    s = synthesize(prep, var)
    assert np.array_equal(s.image, photo.image)
    assert np.array_equal(s.mask, prep.mask)
    assert np.allclose(s.map_points(photo.keypoints_2d), photo.keypoints_2d)


def test_shape_variant_matches_a_direct_rendering(person):
    photo, prep, db, settings = person
    rng = np.random.default_rng(1)
    ious = []
    for _ in range(2):
        var = choose_variation(prep, rng, db, settings, vary_pose=False)
        assert np.linalg.norm(var.shape_offset) >= 1.0 - 1e-9          # a real change
        s = synthesize(prep, var)
        _check_faithful(photo, prep, s, var, ious)
    assert min(ious) >= 0.85


def test_pose_variant_moves_joints_and_matches_a_direct_rendering(person):
    photo, prep, db, settings = person
    assert prep.free_limbs and prep.pose_in_range
    rng = np.random.default_rng(2)
    motions, ious = [], []
    for _ in range(3):
        var = choose_variation(prep, rng, db, settings, vary_shape=False)
        assert var.moved_limbs, var.notes
        assert var.pose_distance_mm <= settings.pose_radius_mm
        s = synthesize(prep, var)
        motions.append(s.joint_motion)
        _check_faithful(photo, prep, s, var, ious)
        emitted = s.map_points(photo.keypoints_2d[:17])
        # the labels are where the person is: every emitted limb joint lies on the new mask
        near = cv2.dilate(s.mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        xy = np.rint(emitted[5:]).astype(int)
        assert near[xy[:, 1], xy[:, 0]].all()
    assert np.mean(motions) >= 0.05
    # the true body in the true pose with the same limb rotations: the fit's small errors in
    # the root and spine turn the new limbs a little, so this holds on average
    assert np.mean(ious) >= 0.85


def _far_from_bones(points_sets, size, distance):
    """(H, W) bool: pixels farther than ``distance`` from every segment of every (2, 2) pair."""
    w, h = size
    near = np.zeros((h, w), np.uint8)
    for a, b in points_sets:
        cv2.line(near, tuple(np.rint(a).astype(int)), tuple(np.rint(b).astype(int)), 1,
                 int(2 * distance))
    return near == 0


def test_a_pose_change_leaves_the_rest_of_the_picture_as_it_was(person):
    """Only where the moved limbs were and went does the picture change: the head, the other
    limbs and the scene keep their pixels exactly (a face the mask left to someone standing in
    front keeps its own pixels, it is not painted over with the background fill)."""
    photo, prep, db, settings = person
    head = np.zeros_like(prep.mask)
    x, y = np.rint(photo.keypoints_2d[0]).astype(int)
    head[y - 6:y + 6, x - 6:x + 6] = True                  # a patch of the face off the mask
    notched = dataclasses.replace(prep, mask=prep.mask & ~head)
    var = choose_variation(notched, np.random.default_rng(2), db, settings, vary_shape=False)
    assert var.moved_limbs, var.notes
    s = synthesize(notched, var)
    new = s.map_points(photo.keypoints_2d)
    k = KEYPOINTS.index
    bones = [(kp[k(a)], kp[k(b)]) for limb in var.moved_limbs for a, b in LIMBS[limb][1].values()
             for kp in (photo.keypoints_2d, new)]
    far = _far_from_bones(bones, prep.fit.image_size, 0.12 * prep.height_px)
    assert far[head].all()
    # (the skinning weights reach a little into the torso: its texture there is resampled)
    assert np.abs(s.image[far].astype(int) - photo.image[far]).max() <= 4


def test_a_limb_never_moves_over_another_person(person):
    """Who is in front is not known and the others keep their pixels: a limb moved over
    another person would vanish behind them, its labels with it."""
    photo, prep, db, settings = person
    grown = cv2.dilate(prep.mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    crowded = dataclasses.replace(prep, others=~grown)         # someone all around them
    var = choose_variation(crowded, np.random.default_rng(2), db, settings, vary_shape=False)
    assert not var.moved_limbs and "off other people" in var.notes[-1]
    s = synthesize(crowded, choose_variation(crowded, np.random.default_rng(2), db, settings, vary_pose=False))
    assert np.array_equal(s.image[~grown], photo.image[~grown])   # and they keep their pixels


def test_a_limb_the_fit_puts_off_its_labels_does_not_move(person):
    photo, prep, _, _ = person
    kp, conf = photo.keypoints_2d.copy(), np.r_[np.ones(17), np.zeros(6)]
    free, reasons = free_limbs(prep.fit, kp, conf, prep.mask)
    assert set(free) == set(prep.free_limbs) and "leg.R" in free
    kp[16] += [0.0, 0.08 * prep.height_px]                 # the right ankle's label lower down
    free, reasons = free_limbs(prep.fit, kp, conf, prep.mask)
    assert "leg.R" not in free and "off its label" in reasons["leg.R"]
    assert set(free) == set(prep.free_limbs) - {"leg.R"}


def test_a_limb_someone_unannotated_stands_in_front_of_does_not_move(person):
    """A band across the right shin taken out of the person mask, as a third player's leg in
    front of it takes it out of an annotation's segmentation (OCHuman 003896): the mask over
    the leg is in two pieces, so the leg is not free; moved, its thigh and its foot would part
    with the background filled between them."""
    photo, prep, _, _ = person
    kp, conf = photo.keypoints_2d, np.r_[np.ones(17), np.zeros(6)]
    knee, ankle = prep.fit.keypoints_2d[KEYPOINTS.index("right_knee")], prep.fit.keypoints_2d[KEYPOINTS.index("right_ankle")]
    middle = (knee + ankle) / 2
    cut = prep.mask.copy()
    y = int(round(middle[1]))
    cut[y - 4:y + 4, int(middle[0]) - 40:int(middle[0]) + 40] = False
    free, reasons = free_limbs(prep.fit, kp, conf, cut)
    assert "leg.R" not in free and "2 pieces" in reasons["leg.R"], reasons.get("leg.R")
    assert set(free) == set(prep.free_limbs) - {"leg.R"}


def test_shape_and_pose_together(person):
    photo, prep, db, settings = person
    var = choose_variation(prep, np.random.default_rng(5), db, settings)
    assert var.moved_limbs and np.linalg.norm(var.shape_offset) >= 1.0 - 1e-9
    s = synthesize(prep, var)
    ious = []
    _check_faithful(photo, prep, s, var, ious)
    assert ious[0] >= 0.8


def test_no_pose_in_range_falls_back_with_a_reason(person):
    photo, prep, db, settings = person
    tight = AugmentSettings(shape_sigma=1.0, pose_radius_mm=1.0)
    far = PoseDatabase(db.rotvecs[:1] * 0 + standing_pose(3)[None], ["far#0"], np.zeros(1))
    p2 = prepare_person(photo.image, photo.keypoints_2d, np.r_[np.ones(17), np.zeros(6)],
                        photo.mask, far, tight)
    var = choose_variation(p2, np.random.default_rng(0), far, tight)
    assert not var.moved_limbs and any("no database pose within" in n for n in var.notes)


def test_a_triangulation_libigl_cannot_skin_is_retried_then_reported(monkeypatch):
    """libigl's bbw fails on some triangulations of a real mask (an OCHuman person at 1500
    vertices): another vertex count is tried, and when none works the person is skipped
    with a reason (a ValueError), not a crash."""
    mask = np.zeros((120, 160), bool)
    mask[20:100, 30:60] = True
    mask[40:50, 60:140] = True
    bones = {"body": np.array([[45.0, 25.0], [45.0, 95.0]]), "arm": np.array([[62.0, 45.0], [135.0, 45.0]])}
    real, sizes = mesh2d.igl.bbw, []

    def failing_once(v, *args, **kwargs):
        sizes.append(len(v))
        if len(sizes) == 1:
            raise RuntimeError("bbw: failed to compute weights")
        return real(v, *args, **kwargs)

    monkeypatch.setattr(mesh2d.igl, "bbw", failing_once)
    m = mesh2d.person_mesh(mask, bones, 600)
    assert len(sizes) == 2 and sizes[0] != sizes[1] and np.allclose(m.weights.sum(1), 1.0)

    def failing(*args, **kwargs):
        raise RuntimeError("bbw: failed to compute weights")

    monkeypatch.setattr(mesh2d.igl, "bbw", failing)
    with pytest.raises(ValueError, match="could not be skinned"):
        mesh2d.person_mesh(mask, bones, 600)


def test_mesh_skinning_is_exact_at_handles_and_maps_points_like_the_texture():
    mask = np.zeros((120, 160), bool)
    mask[20:100, 30:60] = True          # a body
    mask[40:50, 60:140] = True          # an arm held out sideways
    bones = {"body": np.array([[45.0, 25.0], [45.0, 95.0]]), "arm": np.array([[62.0, 45.0], [135.0, 45.0]])}
    m = mesh2d.person_mesh(mask, bones, 600)
    assert np.allclose(m.weights.sum(1), 1.0)
    T = np.tile(np.c_[np.eye(2), np.zeros(2)], (2, 1, 1))
    T[1] = mesh2d.bone_transform([62, 45], [135, 45], [62, 45], [62, 118])    # arm swung down
    new = m.deformed(T)
    tip = mesh2d.map_points(np.array([[135.0, 45.0]]), m.vertices, m.faces, new)[0]
    assert np.allclose(tip, [62, 118], atol=1.5)
    body_pt = mesh2d.map_points(np.array([[40.0, 80.0]]), m.vertices, m.faces, new)[0]
    assert np.allclose(body_pt, [40, 80], atol=0.5)                 # the body stays
    img = np.zeros((120, 160, 3), np.uint8)
    img[mask] = (200, 100, 50)
    rgb, cov, out_mask = mesh2d.render_mesh(img, mask, mask, m.vertices, m.faces, new)
    assert out_mask[100:115, 55:70].any() and not out_mask[42:48, 110:140].any()


def test_invert_backward_map_recovers_a_smooth_warp():
    h, w = 80, 100
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    # output pixel (x, y) shows source pixel (x - 3 - 0.02 y, y + 2)
    map_x, map_y = xs - 3 - 0.02 * ys, ys + 2
    src = np.array([[50.0, 40.0], [20.0, 10.0]])
    dst = invert_backward_map(src, map_x, map_y)
    assert np.allclose(dst, [[50 + 3 + 0.02 * 38, 38], [20 + 3 + 0.02 * 8, 8]], atol=1e-3)


def test_command_end_to_end_with_skips(tmp_path):
    from typer.testing import CliRunner

    from vizcraft.cli import app

    photos = write_annotated_set(tmp_path / "set", count=1, width=256, height=320, seed=1, masks=True)
    bg_dir = tmp_path / "backgrounds"
    bg_dir.mkdir()
    background = np.zeros((320, 256, 3), np.uint8)
    background[:, :, 1] = np.linspace(40, 220, 256)[None].astype(np.uint8)     # a green ramp
    cv2.imwrite(str(bg_dir / "ramp.png"), background[..., ::-1])
    ann = json.loads((tmp_path / "set" / "annotations.json").read_text())
    good = ann["annotations"][0]
    # a second image: one person with a joint outside the image, one tiny person
    ann["images"].append({"id": 2, "file_name": "person_0.png", "width": 256, "height": 320})
    ann["images"][-1]["file_name"] = "copy.png"
    (tmp_path / "set" / "images" / "copy.png").write_bytes((tmp_path / "set" / "images" / "person_0.png").read_bytes())
    outside = dict(good, id=2, image_id=2, keypoints=list(good["keypoints"]))
    outside["keypoints"][9 * 3] = 400.0            # left wrist x beyond the 256 px width
    tiny = dict(good, id=3, image_id=2, keypoints=[v * 0.1 if i % 3 < 2 else v for i, v in enumerate(good["keypoints"])],
                bbox=[v * 0.1 for v in good["bbox"]])
    ann["annotations"] += [outside, tiny]
    # a third image that is not an image at all
    ann["images"].append({"id": 3, "file_name": "corrupt.png", "width": 256, "height": 320})
    (tmp_path / "set" / "images" / "corrupt.png").write_bytes(b"not a png")
    ann["annotations"].append(dict(good, id=4, image_id=3))
    (tmp_path / "set" / "annotations.json").write_text(json.dumps(ann))
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["augment", str(tmp_path / "set" / "images"), "--annotations",
                                 str(tmp_path / "set" / "annotations.json"), "-n", "2", "-o", str(out),
                                 "--pose-radius", "0", "--seed", "4", "--format", "lsp", "--json",
                                 "--masks", str(tmp_path / "set" / "masks"), "--backgrounds", str(bg_dir)])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout[r.stdout.index("{"):])
    assert payload["samples"] == 2 and payload["people"] == 1
    reasons = {(s["image"], s["person"]): s["reason"] for s in payload["skipped"]}
    assert "outside the image" in reasons[("copy.png", 0)] or "outside the image" in reasons[("copy.png", 1)]
    assert any("too small" in v for v in reasons.values())
    assert "cannot read the image" in reasons[("corrupt.png", 0)]
    entries = load_annotations(out / "annotations.json", out)
    assert len(entries) == 2 and all(e.path.exists() for e in entries)
    for e in entries:
        assert e.people[0].layout == "lsp"
        m = cv2.imread(str(out / "masks" / (e.path.stem + ".png")), cv2.IMREAD_GRAYSCALE) > 0
        near = cv2.dilate(m.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        p = e.people[0]
        xy = np.rint(p.joints[p.visibility > 0]).astype(int)
        assert near[xy[:, 1], xy[:, 0]].mean() >= 0.9       # labels sit on the person
        # pasted onto the new background: away from the person it is the background image
        img = cv2.imread(str(e.path))[..., ::-1]
        far = cv2.dilate(m.astype(np.uint8), np.ones((9, 9), np.uint8)) == 0
        assert np.abs(img[far].astype(int) - background[far].astype(int)).max() <= 2
    meta = json.loads((out / "samples.json").read_text())
    assert all(rec["seed"][0] == 4 and rec["shape_offset_norm_sigma"] > 0 for rec in meta["records"])
    assert all(rec["mask_source"] == "given" and rec["background"].endswith("ramp.png") for rec in meta["records"])
    assert (out / "contact_sheet.png").exists()
    # a second run into the same folder is refused, nothing overwritten
    before = (out / "annotations.json").read_bytes()
    r2 = CliRunner().invoke(app, ["augment", str(tmp_path / "set" / "images"), "--annotations",
                                  str(tmp_path / "set" / "annotations.json"), "-o", str(out)])
    assert r2.exit_code != 0 and "not empty" in r2.output
    assert (out / "annotations.json").read_bytes() == before
    assert len(photos) == 1


def test_a_given_3d_pose_resolves_depth():
    """Arm reaching forward, body turned: the 2D joints leave the depths ambiguous (the fit
    without them is ~25 mm off on average); the annotation's 3D pose pins them."""
    import torch

    from vizcraft.augment.annotations import PersonAnnotation
    from vizcraft.augment.dataset import joints_3d_of
    from vizcraft.body.detect import PersonObservation
    from vizcraft.body.fit import fit_person
    from vizcraft.body.model import body_model
    from vizcraft.synthetic.humans import pose_body

    photo = make_synthetic_photo(pose_variant=2, width=400, height=500)
    _, kps = pose_body(photo.body, photo.rotvecs)
    cam = photo.camera.to_camera(kps)[:17]                     # x right, y down, z away
    person = PersonAnnotation(photo.keypoints_2d[:17], np.full(17, 2), "coco",
                              extra={"keypoints_3d": cam.ravel().tolist()})
    j3 = joints_3d_of(person)
    assert np.allclose(j3[:17], cam) and np.isnan(j3[17:]).all()
    conf = np.r_[np.ones(17), np.zeros(6)]
    box = (*photo.keypoints_2d[:17].min(0), *np.ptp(photo.keypoints_2d[:17], 0))
    fit = fit_person(PersonObservation(photo.keypoints_2d, conf, photo.mask, box, (400, 500),
                                       "annotation", joints_3d=j3))
    k = body_model().forward(torch.as_tensor(fit.coefficients)[None],
                             torch.as_tensor(fit.rotvecs)[None])["keypoints"][0].numpy()[:17]
    model_depth = k[:, 2] - k[[11, 12], 2].mean()
    true_depth = -(cam[:, 2] - cam[[11, 12], 2].mean())
    assert np.abs(model_depth - true_depth).mean() < 0.010
    with pytest.raises(ValueError, match="keypoints_3d has 3 joints"):
        joints_3d_of(PersonAnnotation(photo.keypoints_2d[:17], np.full(17, 2), "coco",
                                      extra={"keypoints_3d": [0.0] * 9}))


def test_a_truncated_jpeg_is_refused_with_its_name(tmp_path):
    """OpenCV decodes a JPEG cut short without an error (its missing rows grey); augment
    must not learn from that picture: reading it says which file and why."""
    from vizcraft.images import read_rgb

    image = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    whole, cut = tmp_path / "whole.jpg", tmp_path / "cut.jpg"
    whole.write_bytes(data.tobytes())
    cut.write_bytes(data.tobytes()[: len(data) // 2])
    assert read_rgb(whole).shape == (120, 160, 3)
    with pytest.raises(ValueError, match="cut.jpg: the image file is damaged or cut short"):
        read_rgb(cut)
