"""The body model: measurements, shape space, edits in real units, posing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from vizcraft.body.edit import Body, BodyFileError, edit_body, parse_offset, SUGGESTED_LOCKS
from vizcraft.body.measure import BODY_DENSITY, hull_perimeter, measure_mesh, mesh_volume
from vizcraft.body.model import KEYPOINTS, POSE_JOINTS, body_model
from vizcraft.body.posing import FastPoser
from vizcraft.body.shape_space import ATTRIBUTES, sample_population, shape_space


def _upright(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """trimesh primitives are Z-up; make them Y-up, standing on y = 0."""
    mesh = mesh.copy()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    mesh.apply_translation([0, -mesh.bounds[0, 1], 0])
    return mesh


# -- measurements on analytic shapes ------------------------------------------------------
def test_cylinder_girth_is_its_circumference():
    r, n = 0.15, 256
    cyl = _upright(trimesh.creation.cylinder(radius=r, height=1.7, sections=n))
    m = measure_mesh(cyl.vertices, cyl.faces)
    polygon = 2 * n * r * np.sin(np.pi / n)           # perimeter of the inscribed n-gon
    for girth in ("chest", "waist", "hips"):
        assert m[girth] == pytest.approx(polygon * 100, rel=1e-6)
    assert m["height"] == pytest.approx(170.0, rel=1e-9)
    assert np.isnan(m["leg"])        # one loop at every height: there is no crotch


def test_box_volume_and_weight():
    box = trimesh.creation.box(extents=[0.3, 1.8, 0.2])     # already Y-up: 1.8 m tall
    box.apply_translation([0, 0.9, 0])
    assert mesh_volume(box.vertices, box.faces) == pytest.approx(0.3 * 1.8 * 0.2, rel=1e-12)
    m = measure_mesh(box.vertices, box.faces)
    assert m["weight"] == pytest.approx(0.3 * 1.8 * 0.2 * BODY_DENSITY, rel=1e-12)
    assert m["waist"] == pytest.approx(2 * (0.3 + 0.2) * 100, rel=1e-9)   # hull of a rectangle


def test_two_legs_give_an_inseam():
    """Two 'legs' (boxes) under a 'torso' box: the inseam is the legs' height."""
    legs = [trimesh.creation.box(extents=[0.12, 0.8, 0.12]) for _ in range(2)]
    legs[0].apply_translation([-0.1, 0.4, 0])
    legs[1].apply_translation([0.1, 0.4, 0])
    torso = trimesh.creation.box(extents=[0.4, 0.9, 0.25])
    torso.apply_translation([0, 0.8 + 0.45, 0])
    # one connected surface: the union, so the leg loops really join at the crotch
    body = trimesh.boolean.union([torso, *legs]) if trimesh.boolean.engines_available else None
    if body is None:
        pytest.skip("no boolean engine for the union")
    m = measure_mesh(body.vertices, body.faces)
    assert m["leg"] == pytest.approx(80.0, abs=0.5)


def test_hull_perimeter_bridges_concavities():
    star = np.array([[1, 0], [0.2, 0.2], [0, 1], [-0.2, 0.2], [-1, 0], [-0.2, -0.2], [0, -1], [0.2, -0.2]])
    assert hull_perimeter(star) == pytest.approx(4 * np.sqrt(2))


# -- offsets -----------------------------------------------------------------------------
def test_parse_offset_units():
    assert parse_offset("weight", "+8kg") == 8
    assert parse_offset("waist", "-4cm") == -4
    assert parse_offset("height", "+50mm") == pytest.approx(5)
    assert parse_offset("height", "+1in") == pytest.approx(2.54)
    assert parse_offset("muscle", "+20%") == 20
    assert parse_offset("weight", "3") == 3
    with pytest.raises(ValueError, match="not a kg unit"):
        parse_offset("weight", "+3cm")
    with pytest.raises(ValueError, match="unknown body attribute"):
        parse_offset("shoe", "+1cm")
    with pytest.raises(ValueError, match="signed number"):
        parse_offset("height", "tall")


# -- model and shape space ----------------------------------------------------------------
def test_model_is_y_up_and_faces_plus_z():
    bm = body_model()
    out = bm.forward(torch.as_tensor(shape_space().mean_coefficients)[None])
    v, kp = out["vertices"][0].numpy(), out["keypoints"][0].numpy()
    ext = np.ptp(v, axis=0)
    assert ext[1] > 1.4 and ext[1] > 2 * ext[2]                # tall along y
    nose, l_ear = kp[KEYPOINTS.index("nose")], kp[KEYPOINTS.index("left_ear")]
    assert nose[2] > l_ear[2] + 0.03                           # the face points to +z
    assert kp[KEYPOINTS.index("left_shoulder"), 0] > 0         # the person's left is +x
    assert kp[KEYPOINTS.index("nose"), 1] > kp[KEYPOINTS.index("left_ankle"), 1] + 1.2


def test_shape_space_variance_and_exact_mapping(record_property):
    sp = shape_space()
    captured = float(sp.explained.sum())
    record_property("run_summary", f"PCA: first 20 components capture {captured:.4f} of the "
                    f"population's vertex variance (first: {sp.explained[0]:.3f})")
    assert sp.n_components == 20 and captured > 0.95
    assert np.all(np.diff(sp.explained) <= 1e-12)
    lam = sp.population[:5]
    assert np.allclose(sp.project(sp.coefficients(lam).numpy()), lam, atol=1e-9)
    # population attributes are adult-like
    mean = dict(zip(ATTRIBUTES, sp.attributes.mean(0)))
    assert 150 < mean["height"] < 190 and 50 < mean["weight"] < 95
    assert mean["waist"] < mean["hips"] and mean["leg"] < mean["height"] / 2


def test_fast_poser_matches_the_full_model():
    bm, sp = body_model(), shape_space()
    ids = np.arange(0, bm.n_vertices, 7)
    poser = FastPoser(ids)
    g = torch.Generator().manual_seed(3)
    lam = torch.randn(2, sp.n_components, generator=g, dtype=torch.float64) * torch.as_tensor(sp.stdev)
    rot = 0.4 * torch.randn(2, len(POSE_JOINTS), 3, generator=g, dtype=torch.float64)
    translation = torch.randn(2, 3, generator=g, dtype=torch.float64)
    fast = poser(lam, rot, translation)
    ref = bm.forward(sp.coefficients_torch(lam), rot, translation)
    assert torch.allclose(fast["vertices"], ref["vertices"][:, ids], atol=1e-10)
    assert torch.allclose(fast["keypoints"], ref["keypoints"], atol=1e-10)
    # another vertex set posed alike, and the held-shape path (state computed once)
    state = poser.shape_state(lam)
    every = poser.pose(state, rot, translation, extra=poser.all_vertices())["extra"]
    assert torch.allclose(every, ref["vertices"], atol=1e-10)
    # a held shape (no gradient) poses from the 15 moving bones alone: the same vertices,
    # keypoints and pose gradients as the path through all 104 bones
    some = poser.vertex_set(np.arange(3, bm.n_vertices, 50))
    live = poser.shape_state(lam.clone().requires_grad_(True))
    outs, grads = [], []
    for st in (state, live):
        r = rot.clone().requires_grad_(True)
        out = poser.pose(st, r, translation, extra=some)
        sum(v.square().sum() for v in out.values()).backward(inputs=[r])
        outs.append(out)
        grads.append(r.grad)
    for key in ("vertices", "keypoints", "extra"):
        assert torch.allclose(outs[0][key], outs[1][key].detach(), atol=1e-10)
    assert torch.allclose(grads[0], grads[1], atol=1e-8)
    # the main-bone kinematics' closed-form rest skeleton is Anny's chain of products
    rest = poser.rest_bone_poses(sp.coefficients_torch(lam))
    _, world = bm.anny.get_bone_transforms(torch.eye(4, dtype=torch.float64).expand(2, len(bm.bone_labels), 4, 4), rest)
    assert torch.allclose(poser.rig.rest_world(rest), world[..., :3, :], atol=1e-12)
    # the fitter's first-order skeleton: exact at its shape, sub-millimetre 0.1 sigma away
    linear = poser.linear_skeleton(lam[0])
    near = lam[:1] + 0.1 * torch.randn(1, sp.n_components, generator=g, dtype=torch.float64) * torch.as_tensor(sp.stdev)
    for shape, tol in ((lam[:1], 1e-9), (near, 3e-4)):
        exact = poser.pose(poser.shape_state(shape), rot[:1])["vertices"]
        approx = poser.pose(poser.shape_state(shape, skeleton=linear), rot[:1])["vertices"]
        assert (exact - approx).abs().max() < tol


@pytest.mark.parametrize("n_poses,n_shapes", [(1, 1), (3, 1), (3, 3)])
def test_the_numpy_kinematic_chain_matches_autograd_through_the_torch_one(n_poses, n_shapes):
    """posed_bones (one hand-differentiated node) against MainBones.posed after
    pose_rotations (autograd through ~60 torch operations): the bones' transforms and the
    gradients of a loss with respect to the rotations, the shape's rest transforms (a shape
    batch of one broadcast over the poses, or one shape each) and the root translation;
    including a joint at rest and one turned by 1e-5 rad, where Rodrigues' coefficients and
    their derivatives switch to series."""
    from vizcraft.body.kinematics import posed_bones

    bm, sp = body_model(), shape_space()
    poser = FastPoser(np.arange(0, bm.n_vertices, 97))
    g = torch.Generator().manual_seed(11)
    lam = 0.5 * torch.randn(n_shapes, sp.n_components, generator=g, dtype=torch.float64) * torch.as_tensor(sp.stdev)
    with torch.no_grad():
        _, K = poser.skeleton(lam)
    K = K.clone().requires_grad_(True)
    rot = 0.6 * torch.randn(n_poses, len(POSE_JOINTS), 3, generator=g, dtype=torch.float64)
    rot[0, 3], rot[0, 4] = 0.0, torch.tensor([1e-5, 0.0, 0.0])
    rot.requires_grad_(True)
    translation = torch.randn(n_poses, 3, generator=g, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(n_poses, 15, 3, 4, generator=g, dtype=torch.float64)

    reference = poser.rig.posed(K, *bm.pose_rotations(rot, translation))
    fast = posed_bones(poser.rig, bm, K, rot, translation)
    assert torch.allclose(fast, reference, atol=1e-13)
    expected = torch.autograd.grad((reference * weights).sum(), [rot, K, translation])
    got = torch.autograd.grad((fast * weights).sum(), [rot, K, translation])
    for e, o in zip(expected, got):
        assert o.shape == e.shape
        assert torch.allclose(o, e, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("n_transforms,n_rest", [(1, 1), (3, 1), (1, 3), (3, 3)])
def test_the_sparse_skinning_nodes_match_dense_torch_arithmetic(n_transforms, n_rest):
    """skin (sparse weights, numpy) against the dense (N, J) weight product in torch, and
    held_products against torch's batched product: values and gradients, with either
    batch broadcast over the other, and with an output the loss leaves out (no gradient
    arrives for it)."""
    from vizcraft.body.skinning import held_products, skin, sparse_weights

    bm = body_model()
    a = bm.anny
    ids = torch.arange(0, bm.n_vertices, 7)
    g = torch.Generator().manual_seed(5)
    dt = torch.float64
    weights = sparse_weights(a.vertex_bone_indices[ids].numpy(), a.vertex_bone_weights[ids].numpy(),
                             len(bm.bone_labels))
    dense = torch.from_numpy(weights[0].toarray())
    # the sparse matrix is Anny's weights: each vertex's add up to one
    assert np.allclose(dense.sum(1).numpy(), 1.0, atol=1e-6)
    T34 = torch.randn(n_transforms, len(bm.bone_labels), 3, 4, generator=g, dtype=dt, requires_grad=True)
    rest = torch.randn(n_rest, len(ids), 3, generator=g, dtype=dt, requires_grad=True)
    b = max(n_transforms, n_rest)
    w_out = torch.randn(b, len(ids), 3, generator=g, dtype=dt)

    blended = torch.matmul(dense, T34.flatten(2)).reshape(n_transforms, -1, 3, 4).expand(b, -1, -1, -1)
    reference = (blended[..., :3] @ rest.expand(b, -1, -1)[..., None])[..., 0] + blended[..., 3]
    fast = skin(T34, rest, weights)
    assert fast.shape == reference.shape and torch.allclose(fast, reference, atol=1e-12)
    expected = torch.autograd.grad((reference * w_out).sum(), [T34, rest], retain_graph=True)
    got = torch.autograd.grad((fast * w_out).sum(), [T34, rest], retain_graph=True)
    for e, o in zip(expected, got):
        assert o.shape == e.shape and torch.allclose(o, e, rtol=1e-10, atol=1e-11)
    # a plain sum's gradient arrives expanded (zero strides): the same gradients
    for e, o in zip(torch.autograd.grad(reference.sum(), [T34, rest]), torch.autograd.grad(fast.sum(), [T34, rest])):
        assert torch.allclose(o, e, rtol=1e-10, atol=1e-11)

    rows = torch.randn(b, 3, 60, generator=g, dtype=dt, requires_grad=True)
    grouped = [torch.randn(n, 60, m, generator=g, dtype=dt) for n, m in ((1, 23), (b, 500), (1, 40))]
    reference = [(rows @ x).transpose(-1, -2) for x in grouped]
    fast = held_products(rows, *grouped)
    for e, o in zip(reference, fast):
        assert o.shape == e.shape and torch.allclose(o, e, atol=1e-12)
    loss_weights = [torch.randn(e.shape, generator=g, dtype=dt) for e in reference[:2]]   # the third unused
    expected = torch.autograd.grad(sum((e * w).sum() for e, w in zip(reference, loss_weights)), rows,
                                   retain_graph=True)[0]
    got = torch.autograd.grad(sum((o * w).sum() for o, w in zip(fast, loss_weights)), rows, retain_graph=True)[0]
    assert torch.allclose(got, expected, rtol=1e-10, atol=1e-11)
    expected = torch.autograd.grad(reference[1].sum(), rows)[0]
    got = torch.autograd.grad(fast[1].sum(), rows)[0]
    assert torch.allclose(got, expected, rtol=1e-10, atol=1e-11)


# -- edits ---------------------------------------------------------------------------------
def _plausible_bodies(n: int, seed: int = 7) -> list[Body]:
    """Sampled adults that lie within 2.5 population standard deviations."""
    sp, bm = shape_space(), body_model()
    phen, local = sample_population(4 * n, seed)
    bodies = []
    for i in range(len(phen)):
        c = bm.coefficients(phen[i:i + 1], local[i:i + 1])[0].numpy()
        b = Body(c, float(phen[i, 2]) * 100)
        if sp.sigma_distance(b.pca())[0] <= 2.5:
            bodies.append(b)
        if len(bodies) == n:
            break
    return bodies


@pytest.mark.parametrize("attribute,offset", [("weight", 10.0), ("height", 5.0), ("waist", -4.0)])
def test_edits_land_within_tolerance_with_locks(attribute, offset, record_property):
    bodies = _plausible_bodies(4)
    assert len(bodies) == 4
    locks = SUGGESTED_LOCKS[attribute]
    lines = []
    for b in bodies:
        r = edit_body(b, {attribute: offset}, locks=locks)
        achieved = r.after[attribute] - r.before[attribute]
        assert achieved == pytest.approx(offset, abs=1.0)
        for lk in locks:
            assert abs(r.after[lk] - r.before[lk]) <= 1.0, (lk, r.before[lk], r.after[lk])
        assert r.sigma <= 3.0
        lines.append(f"{attribute} {offset:+g}: achieved {achieved:+.2f}, locked drift "
                     + ", ".join(f"{lk} {r.after[lk] - r.before[lk]:+.2f}" for lk in locks)
                     + f", sigma {r.sigma:.2f}")
    record_property("run_summary", "\n".join(lines))


def test_an_edit_out_of_the_range_of_real_bodies_is_flagged():
    b = Body.default()
    assert edit_body(b, {"weight": 8.0}, locks=["height"]).plausibility_note() is None
    # heavier with a slimmer waist and the chest, hips and height held: only the limbs and
    # muscle can take the weight
    far = edit_body(b, {"weight": 15.0, "waist": -8.0}, locks=["chest", "height", "hips"])
    assert far.sigma > 3 and far.sigma >= far.sigma_before + 1
    note = far.plausibility_note()
    assert note is not None and f"{far.sigma:.1f} standard deviations" in note


def test_side_effects_beyond_the_populations_correlations_are_reported():
    b = Body.default()
    usual = edit_body(b, {"weight": 10.0, "height": 5.0, "waist": -4.0})
    assert usual.side_effects() == {} and usual.warnings() == []
    assert usual.after["waist"] - usual.before["waist"] == pytest.approx(-4.0, abs=0.5)
    # lighter with the height and waist held: the model takes hip girth the wrong way
    odd = edit_body(b, {"weight": -25.0}, locks=["height", "waist"])
    effects = odd.side_effects()
    assert "hips" in effects and effects["hips"]["change"] > 0 > effects["hips"]["expected"]
    assert "height" not in effects and "waist" not in effects and "weight" not in effects
    assert any("also moved what was not asked for: hips" in w for w in odd.warnings())


def test_a_fit_out_of_the_range_of_real_bodies_is_flagged_where_it_came_from():
    b = Body.default()
    far = Body.from_pca(b.pca() + np.eye(len(b.pca()))[0] * 4.2 * shape_space().stdev[0])
    r = edit_body(far, {"weight": 2.0})
    assert r.sigma_before == pytest.approx(4.2, abs=0.05)
    assert not any("probably not one whole person" in w for w in r.warnings())     # a body file is the user's
    note = r.warnings("the body fitted to frames 3-22")[0]
    assert note.startswith("the body fitted to frames 3-22 is 4.2 standard deviations") and "--person" in note
    assert edit_body(b, {"weight": 2.0}).warnings("the body fitted to the photo") == []


def test_combined_edit_and_free_attributes_follow_correlations():
    b = Body.default()
    r = edit_body(b, {"height": 10.0}, locks=[])
    assert r.after["height"] - r.before["height"] == pytest.approx(10, abs=1)
    assert r.after["leg"] > r.before["leg"] + 2       # taller people have longer legs
    r2 = edit_body(b, {"weight": 10.0, "height": 5.0, "waist": -4.0})
    for a, d in {"weight": 10, "height": 5, "waist": -4}.items():
        assert r2.after[a] - r2.before[a] == pytest.approx(d, abs=1.0)


def test_quick_edit_predicts_what_the_mesh_measures():
    # the interactive preview's quick pass: the linear map alone, measurements predicted
    b = Body.default()
    before = b.measure()
    quick = edit_body(b, {"weight": 8.0}, locks=["height"], max_iter=0, before=before, measure_result=False)
    assert quick.iterations == 0 and quick.before == before
    measured = quick.body.measure()
    for a in ("height", "weight", "waist"):
        assert abs(quick.after[a] - measured[a]) < 1.5, (a, quick.after[a], measured[a])
    assert abs((quick.after["weight"] - before["weight"]) - 8.0) < 0.3     # what the map promises
    # the same first step as the measured edit
    exact0 = edit_body(b, {"weight": 8.0}, locks=["height"], max_iter=0)
    np.testing.assert_allclose(quick.body.coefficients, exact0.body.coefficients)


def test_edit_is_deterministic_and_validates():
    a = edit_body(Body.default(), {"weight": 5.0}, locks=["height"])
    b = edit_body(Body.default(), {"weight": 5.0}, locks=["height"])
    assert np.array_equal(a.body.coefficients, b.body.coefficients)
    with pytest.raises(ValueError, match="both edited and locked"):
        edit_body(Body.default(), {"weight": 5.0}, locks=["weight"])
    with pytest.raises(ValueError, match="unknown body attribute"):
        edit_body(Body.default(), {"nose": 1.0})
    same = edit_body(Body.default(), {})
    assert np.array_equal(same.body.coefficients, Body.default().coefficients)


def test_body_files_round_trip_and_errors(tmp_path):
    b = Body.from_phenotypes({"gender": 0.9, "weight": 0.7}, {"measure-waist-circ-incr": 0.3})
    b.save(tmp_path / "b.json")
    again = Body.load(tmp_path / "b.json")
    assert np.array_equal(again.coefficients, b.coefficients) and again.muscle == b.muscle
    (tmp_path / "p.json").write_text(json.dumps({"phenotypes": {"height": 0.8}}))
    assert Body.load(tmp_path / "p.json").measure()["height"] > Body.from_phenotypes({}).measure()["height"]
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(BodyFileError, match="bad.json"):
        Body.load(tmp_path / "bad.json")
    (tmp_path / "bad2.json").write_text(json.dumps({"phenotypes": {"shoe_size": 1}}))
    with pytest.raises(BodyFileError, match="shoe_size"):
        Body.load(tmp_path / "bad2.json")
    (tmp_path / "bad3.json").write_text(json.dumps({"pca": [1, 2]}))
    with pytest.raises(BodyFileError, match="bad3.json"):
        Body.load(tmp_path / "bad3.json")


def test_rest_mesh_is_metres_on_the_floor():
    v, f = Body.default().rest_mesh()
    assert v[:, 1].min() == pytest.approx(0.0, abs=1e-12)
    assert 1.4 < v[:, 1].max() < 2.1
    assert f.shape[1] == 3 and f.max() < len(v)


def test_the_outline_search_renders_a_tall_person_smaller_and_finds_the_same_outline():
    from vizcraft.body.fit import OUTLINE_MAX_HEIGHT, _cropped_view, silhouette_of
    from vizcraft.body.outline import contour_vertices
    from vizcraft.geometry.camera import OrthoCamera

    v, _ = Body.default().rest_mesh()
    # a person ~1,500 px tall in portrait 1080p, as in the shared basketball clip
    cam = OrthoCamera(1500.0 / np.ptp(v[:, 1]), np.array([540.0, 1700.0]))
    full_cam, full_size = _cropped_view(cam, v, (1080, 1920), max_height=10**6)
    small_cam, small_size = _cropped_view(cam, v, (1080, 1920))
    assert full_size[1] > 1400 and small_size[1] == OUTLINE_MAX_HEIGHT
    full = contour_vertices(v, full_cam, full_size, 400, silhouette=silhouette_of(v, full_cam, full_size))
    small = contour_vertices(v, small_cam, small_size, 400, silhouette=silhouette_of(v, small_cam, small_size))
    assert len(small) == len(full) == 400
    # the vertices found at 600 px lie on the full-resolution outline: each within a few
    # pixels (of 1,500) of a vertex found there, most of them the same vertices
    uv = cam.project(v)
    gap = np.linalg.norm(uv[small][:, None] - uv[full][None], axis=2).min(1)
    assert np.median(gap) < 1.0 and np.percentile(gap, 95) < 7.0     # 5.7 px; 13 rendered 150 px high


def test_the_fitters_mask_renderer_draws_the_photo_renderers_mask():
    """render_mask is render_body's coverage without shading or multisampling: pixel for pixel,
    through a posed body and a pinhole camera, and again after other faces were drawn."""
    from vizcraft.synthetic.humans import pose_body
    from vizcraft.geometry.camera import PinholeCamera
    from vizcraft.render.human import render_body, render_mask

    faces = body_model().faces
    rot = np.zeros((len(POSE_JOINTS), 3))
    rot[POSE_JOINTS.index("upperarm01.L"), 2] = -1.0       # an arm raised across the outline
    rot[0, 1] = 0.6
    v, _ = pose_body(Body.default(), rot)
    cam = PinholeCamera.looking_at([0.5, 1.2, 4.0], [0.0, 0.9, 0.0], 700.0, 320, 400)
    photo = render_body(v, faces, np.full((len(v), 3), 0.5), cam, samples=0).mask
    assert 5000 < photo.sum() < 0.5 * photo.size
    np.testing.assert_array_equal(render_mask(v, faces, cam), photo)
    render_mask(v[:3], np.array([[0, 1, 2]]), cam)          # other buffers, then the body again
    np.testing.assert_array_equal(render_mask(v, faces, cam), photo)
