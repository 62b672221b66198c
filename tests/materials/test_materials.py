"""Material memex: BP, fixations, descriptors, material mapping, bandwidths, bad input, CLI."""

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from vizcraft.analysis import analyze_shape
from vizcraft.corpus import Corpus, analyze_paths
from vizcraft.synthetic import generate_corpus, make_shape, write_fixture
from vizcraft.geometry import Material, load_shape
from vizcraft.geometry.frames import pca_frame
from vizcraft.materials import descriptors as D
from vizcraft.materials.bp import PairwiseBP, brute_force_marginals, loopy_bp
from vizcraft.materials.cli import app
from vizcraft.materials.evaluate import evaluate
from vizcraft.materials.factor_graph import (QueryFactors, QueryGraph, compute_factors, object_palette,
                                             rank_alternatives)
from vizcraft.materials.material_space import (candidate_materials, material_from_vector, material_vector)
from vizcraft.materials.memex import (MemexError, database_view, describe_analysis,
                                      load_or_build_memex, memex_path, memex_record)
from vizcraft.materials.novelty import object_novelty
from vizcraft.materials.session import MaterialSession, transfer_materials
from vizcraft.materials.similarity import (material_bandwidth, object_bandwidth, part_bandwidth_direct,
                                           part_bandwidths_from_neighbours, spatial_bandwidth)

runner = CliRunner()


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def proc(tmp_path_factory):
    """A procedural database (vehicles, chairs, tables, robots) with its memex, and a query car."""
    root = tmp_path_factory.mktemp("materials")
    generate_corpus(root / "models", per_category=2, seed=0, categories=("vehicle", "chair", "table", "robot"),
                    exploded=())
    analyze_paths([root / "models"], root / "corpus", workers=1)
    corpus = Corpus(root / "corpus")
    memex, rebuilt = load_or_build_memex(corpus, workers=1)
    scene, truth = make_shape("vehicle", 7)
    car_path = write_fixture(scene, truth, root / "query" / "car.glb")
    car = analyze_shape(load_shape(car_path))
    return {"root": root, "corpus": corpus, "memex": memex, "rebuilt": rebuilt, "car_path": car_path,
            "car": car, "car_record": describe_analysis(car)}


def random_graph_problem(rng, n, c, edges, strength=1.0):
    unary = rng.random((n, c)) + 0.05
    pair = np.exp(strength * rng.standard_normal((len(edges), c, c)))
    return unary, np.asarray(edges), pair


# ----------------------------------------------------------------------------- belief propagation
def test_bp_is_exact_on_trees():
    rng = np.random.default_rng(1)
    edges = [(0, 1), (1, 2), (1, 3), (3, 4), (3, 5), (5, 6)]
    for trial in range(5):
        unary, e, pair = random_graph_problem(rng, 7, 3, edges, strength=1.5)
        exact = brute_force_marginals(unary, e, pair)
        for damping in (0.0, 0.5):
            res = loopy_bp(unary, e, pair, damping=damping, tol=1e-12, max_iter=500)
            assert res.converged
            assert np.abs(res.marginals - exact).max() < 1e-9


def test_bp_converges_on_loopy_graphs_close_to_exact():
    rng = np.random.default_rng(2)
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (3, 4)]  # two triangles sharing an edge
    worst = 0.0
    for trial in range(5):
        unary, e, pair = random_graph_problem(rng, 5, 3, edges, strength=0.3)
        res = loopy_bp(unary, e, pair, damping=0.5, tol=1e-10, max_iter=1000)
        assert res.converged and res.iterations < 1000
        worst = max(worst, np.abs(res.marginals - brute_force_marginals(unary, e, pair)).max())
    assert worst < 0.02  # weak loops: BP is a close approximation
    # a strongly coupled loop still converges (with damping) to a proper distribution
    unary, e, pair = random_graph_problem(rng, 5, 4, edges, strength=2.0)
    res = loopy_bp(unary, e, pair, damping=0.5, tol=1e-8, max_iter=2000)
    assert res.converged and np.allclose(res.marginals.sum(1), 1.0)


def test_bp_fixed_iterations_and_float32():
    rng = np.random.default_rng(3)
    unary, e, pair = random_graph_problem(rng, 6, 5, [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3)])
    res = PairwiseBP(6, e, pair).run(unary, max_iter=17, fixed_iterations=True, tol=1.0)
    assert res.iterations == 17
    r64 = PairwiseBP(6, e, pair).run(unary, tol=1e-9, max_iter=500)
    r32 = PairwiseBP(6, e, pair, dtype=np.float32).run(unary, tol=1e-6, max_iter=500)
    assert np.abs(r64.marginals - r32.marginals).max() < 1e-4
    # factors sharing one symmetric potential take the dense-GEMM path: same result
    shared = np.exp(rng.standard_normal((5, 5)))
    shared = shared + shared.T
    is_shared = np.array([True, False, True, False, True, True])
    mixed = pair.copy()
    mixed[is_shared] = shared
    plain = PairwiseBP(6, e, mixed).run(unary, tol=1e-10, max_iter=500)
    fast = PairwiseBP(6, e, mixed, shared=shared, is_shared=is_shared).run(unary, tol=1e-10, max_iter=500)
    assert np.abs(plain.marginals - fast.marginals).max() < 1e-9


# ----------------------------------------------------------------------------- fixation semantics
def synthetic_factors(rng, n=5, c=4):
    edges = np.array([(0, 1), (1, 2), (2, 3), (1, 4)])  # a tree: BP is exact
    g = QueryGraph(edges, np.ones(len(edges), bool), np.zeros(len(edges), bool), np.ones(len(edges)),
                   np.zeros(len(edges)))
    return QueryFactors(
        unary_raw=rng.random((n, c)) + 0.1, contact_raw=rng.random((len(edges), c, c)) + 0.1, graph=g,
        candidate_vectors=rng.random((c, 8)), candidate_materials=[Material(name=f"m{k}") for k in range(c)],
        sigma_material=0.1, unary_weights=np.zeros((n, 0)), unary_vectors=np.zeros((0, 8)),
        contact_weights=np.zeros((len(edges), 0)), contact_u=np.zeros((len(edges), 0, 8)),
        contact_v=np.zeros((len(edges), 0, 8)), similar_objects=np.zeros(0, np.int64),
        object_similarity=np.zeros(0))


def test_fixing_removes_the_variable_and_reduces_pairwise_factors_to_unaries():
    rng = np.random.default_rng(4)
    f = synthetic_factors(rng)
    s = MaterialSession(f, [f"p{i}" for i in range(5)], dtype=np.float64, tol=1e-12, max_iter=500)
    unary, edges, pair = f.potentials()
    before = s.marginals.copy()
    assert np.allclose(before, brute_force_marginals(unary, edges, pair), atol=1e-8)
    s.fix("p1", 2)
    free, u, e, pw = s.reduced_problem()
    assert list(free) == [0, 2, 3, 4]
    assert len(e) == 1  # only (2, 3) survives; (0,1), (1,2), (1,4) became unaries
    expect0 = unary[0] * pair[0][:, 2]
    assert np.allclose(u[0], expect0 / expect0.sum())
    expect2 = unary[2] * pair[1][2, :]
    assert np.allclose(u[1], expect2 / expect2.sum())
    # the marginals are the exact conditionals given p1 = 2
    exact = brute_force_marginals(unary, edges, pair)  # unconditioned, for shape
    cond = _conditional(unary, edges, pair, var=1, state=2)
    assert np.allclose(s.marginals[[0, 2, 3, 4]], cond[[0, 2, 3, 4]], atol=1e-8)
    assert s.marginals[1, 2] == 1.0 and exact.shape == cond.shape
    # BP on the reduced graph gives the same marginals as the session's clamped, warm-started run
    reduced = PairwiseBP(len(free), e, pw).run(u, max_iter=500, tol=1e-12)
    assert np.allclose(reduced.marginals, s.marginals[free], atol=1e-8)
    s.unfix("p1")
    assert np.array_equal(s.marginals, before)  # restored exactly


def test_the_choice_is_the_most_probable_kind_of_material_then_its_most_probable_shade():
    """One wood candidate more probable than each of three metals, the metals more probable
    together: the part is given the best metal (a material of the wrong kind is what users
    see); candidates whose names say no class are not pooled; a fixed part keeps its choice."""
    rng = np.random.default_rng(4)
    f = synthetic_factors(rng, c=5)
    f.candidate_materials = [Material(name=n) for n in ("DarkWood", "metalDark", "Metal", "Chrome", "Grey")]
    f.graph = QueryGraph(np.zeros((0, 2), np.int64), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), np.zeros(0))
    f.contact_raw = np.zeros((0, 5, 5))
    f.unary_raw = np.tile([0.3, 0.25, 0.2, 0.15, 0.1], (5, 1))
    f.unary_raw[1] = [0.4, 0.15, 0.1, 0.1, 0.25]          # the wood outweighs the metals: wood
    s = MaterialSession(f, [f"p{i}" for i in range(5)], dtype=np.float64)
    assert s.marginals[0].argmax() == 0                      # the single most probable candidate: wood
    assert s.assignment().tolist() == [1, 0, 1, 1, 1]
    assert s.ranking()[0, 0] == 1 and s.suggest("p0", 2)[0].name == "metalDark"
    first, second = s.suggest("p0", 2)
    assert (first.material_class, second.material_class) == ("metal", "wood")
    assert np.isclose(first.class_probability, s.marginals[0, 1:4].sum()) and first.class_probability > 0.5
    assert np.isclose(second.class_probability, s.marginals[0, 0])
    f.candidate_materials[1:4] = [Material(name=n) for n in ("Grey", "Material.003", "F2F2F2")]
    s = MaterialSession(f, [f"p{i}" for i in range(5)], dtype=np.float64)
    assert s.assignment().tolist() == [0] * 5                # no class: nothing to pool
    s.fix("p0", 4)
    assert s.assignment()[0] == 4


def _conditional(unary, edges, pair, var, state):
    u = unary.copy()
    u[var] = 0.0
    u[var, state] = 1.0
    return brute_force_marginals(np.maximum(u, 1e-300), edges, pair)


def test_fixing_one_wheel_moves_the_similar_wheels(proc):
    db = database_view(proc["memex"])
    s = MaterialSession.from_record(proc["car_record"], db)
    names = s.part_names
    wheels = [i for i, n in enumerate(names) if n.startswith("wheel")]
    assert len(wheels) >= 4
    first = wheels[0]
    current = int(s.assignment()[first])
    alt = next(x.candidate for x in s.suggest(first, 100) if x.candidate != current)
    changed = s.fix(first, alt)
    assert all(int(s.assignment()[w]) == alt for w in wheels)
    assert set(wheels[1:]) <= set(changed)
    s.unfix(first)
    assert int(s.assignment()[wheels[1]]) == current


def test_alternatives_follow_the_first_choice_with_the_similar_objects_materials(proc):
    marginals = np.array([[0.70, 0.20, 0.06, 0.04], [0.10, 0.10, 0.50, 0.30]])
    palette = np.array([0.0, 0.0, 0.0, 1.0])
    # no palette: the marginals' order
    assert rank_alternatives(marginals, None, 0.0).tolist() == [[0, 1, 2, 3], [2, 3, 0, 1]]
    # the most similar object's material comes first among the alternatives, never before
    # the model's own choice
    assert rank_alternatives(marginals, palette, 3.0).tolist() == [[0, 3, 1, 2], [2, 3, 0, 1]]
    assert rank_alternatives(marginals, palette, 3.0, chosen=np.array([1, 0]))[:, 0].tolist() == [1, 0]
    # the session ranks its suggestions so, and the palette is the most similar objects' materials
    db = database_view(proc["memex"])
    s = MaterialSession.from_record(proc["car_record"], db)
    f = s.factors
    assert f.palette is not None and f.palette.max() == 1.0 and f.palette_weight > 0
    nearest = object_palette(proc["memex"], f.similar_objects[:1], db.parts, f.candidate_vectors)
    assert np.array_equal(nearest > 0, f.palette == 1.0)
    for part in range(s.n_parts):
        suggestions = s.suggest(part, 5)
        got = [x.candidate for x in suggestions]
        assert got[0] == int(s.assignment()[part]) and got == s.ranking()[part, :5].tolist()
        assert [x.similar_objects for x in suggestions] == [bool(f.palette[c] > 0) for c in got]


def test_added_material_grows_every_factor_consistently(proc):
    db = database_view(proc["memex"])
    f = compute_factors(proc["car_record"], db)
    C, F = f.n_candidates, len(f.graph.edges)
    k = 1
    new = f.add_candidate(f.candidate_vectors[k], replace(f.candidate_materials[k], name="copy"))
    assert new == C and f.unary_raw.shape == (f.n_vars, C + 1) and f.contact_raw.shape == (F, C + 1, C + 1)
    # a copy of candidate k gets exactly candidate k's sums
    assert np.allclose(f.unary_raw[:, C], f.unary_raw[:, k])
    ce = f.graph.is_contact
    assert np.allclose(f.contact_raw[ce][:, C, :C], f.contact_raw[ce][:, k, :C], rtol=1e-6, atol=1e-12)
    assert np.allclose(f.contact_raw[ce][:, :C, C], f.contact_raw[ce][:, :C, k], rtol=1e-6, atol=1e-12)
    s = MaterialSession(f, proc["car_record"].part_names)
    c2 = s.add_material(np.array([0.9, 0.1, 0.1, 0.3, 0.3, 0.3, 0.5, 0.0]), name="slider red")
    assert c2 == C + 1 and s.marginals.shape[1] == C + 2 and np.isfinite(s.marginals).all()
    # no database object uses the new materials: the palette grows by nothing for them
    assert len(f.palette) == C + 2 and (f.palette[C:] == 0).all()
    s.fix(0, c2)
    assert s.assignment()[0] == c2
    assert [x.candidate for x in s.suggest(0, 3)][0] == c2 and s.ranking().shape == (s.n_parts, C + 2)


# ----------------------------------------------------------------------------- materials
def test_phong_and_pbr_map_to_the_thesis_8_vector():
    m = Material.from_phong("steel", kd=(0.1, 0.2, 0.3), ks=(0.8, 0.027, 0.0), ns=300 * 0.5 ** 4, d=0.75)
    v = material_vector(m)
    assert np.allclose(v, [0.1, 0.2, 0.3, 0.8 ** (1 / 3), 0.3, 0.0, 0.5, 0.25])
    # glossiness is capped at 300
    assert material_vector(Material.from_phong("x", ns=900))[6] == 1.0
    # metallic-roughness goes through the record's Phong view
    pbr = Material.from_metallic_roughness("gold", (1.0, 0.8, 0.2, 1.0), metallic=1.0, roughness=0.5)
    vp = material_vector(pbr)
    assert np.allclose(vp[:3], 0.0) and np.allclose(vp[3:6], np.cbrt([1.0, 0.8, 0.2]))
    assert np.isclose(vp[6], (min(2 / 0.5 ** 4 - 2, 300) / 300) ** 0.25)
    glass = Material.from_metallic_roughness("glass", (0.9, 0.9, 0.9, 1.0), 0.0, 0.1, transmission=1.0)
    assert material_vector(glass)[7] == 1.0
    # a dielectric: Kd = base, Ks = 0.04
    plastic = Material.from_metallic_roughness("p", (0.5, 0.25, 0.0, 1.0), 0.0, 1.0)
    assert np.allclose(material_vector(plastic)[:6], [0.5, 0.25, 0.0, *([0.04 ** (1 / 3)] * 3)])
    # specular-glossiness is read as Phong; a palette texture colour multiplies the diffuse
    sg = Material.from_specular_glossiness("sg", diffuse=(0.5, 0.5, 0.5, 1), specular=(0.2, 0.2, 0.2), glossiness=0.8)
    assert np.allclose(material_vector(sg)[:6], [0.5] * 3 + [0.2 ** (1 / 3)] * 3)
    tex = plastic.with_texture_color((0.5, 1.0, 1.0, 1.0))
    assert np.isclose(material_vector(tex)[0], 0.25)
    # back to a Phong material and through glTF (KHR_materials_specular) without loss
    back = material_from_vector(v)
    assert np.allclose(material_vector(back), v, atol=1e-9)
    assert np.allclose(material_vector(Material.from_gltf(back.to_gltf())), v, atol=1e-6)


def test_candidates_are_real_materials_one_per_cluster():
    rng = np.random.default_rng(5)
    centres = rng.random((6, 8))
    vectors = np.repeat(centres, 30, axis=0) + 0.01 * rng.random((180, 8))
    idx = candidate_materials(vectors, max_clusters=6, seed=0)
    assert len(idx) == 6
    # one per true cluster
    owner = np.argmin(np.abs(vectors[idx][:, None] - centres[None]).sum(-1), axis=1)
    assert sorted(owner) == list(range(6))
    few = candidate_materials(centres[:3], max_clusters=100)
    assert sorted(few) == [0, 1, 2]


# ----------------------------------------------------------------------------- bandwidths
def test_bandwidths_follow_the_thesis_definitions():
    d = np.array([0.1, 0.2, 0.3, 0.35, 1.0])
    diffs = np.abs(d[:, None] - d[None])[np.triu_indices(5, 1)]
    assert np.isclose(spatial_bandwidth(d, 0.03), np.quantile(diffs, 0.03))
    rng = np.random.default_rng(6)
    v = rng.random((40, 8))
    v[:10] = v[0]  # exact repeats do not count
    l1 = np.abs(v[:, None] - v[None]).sum(-1)[np.triu_indices(40, 1)]
    assert np.isclose(material_bandwidth(v, 0.01), np.quantile(l1[l1 > 1e-9], 0.01))
    obj = rng.random(50) * 10
    assert np.isclose(object_bandwidth(obj, 15), np.sort(obj)[14])
    # per-part sigma_p from stored neighbours with objects left out == direct quantile
    desc = rng.random((60, 5)) * 10
    objects = np.repeat(np.arange(12), 5)
    full = np.abs(desc[:, None] - desc[None]).sum(-1)
    np.fill_diagonal(full, np.inf)
    order = np.argsort(full, axis=1)[:, :59]
    near_d = np.take_along_axis(full, order, 1)
    sig = part_bandwidths_from_neighbours(near_d, objects[order], 55, excluded_objects=[3], fraction=0.1, floor=0)
    keep = objects != 3
    for i in np.flatnonzero(keep)[:10]:
        row = np.sort(full[i, keep & (np.arange(60) != i)])
        assert np.isclose(sig[i], row[int(np.ceil(0.1 * 54)) - 1])
    direct = part_bandwidth_direct(full[:3, :][:, keep], 0.1, floor=0)
    assert np.allclose(direct, [np.quantile(full[i, keep][np.isfinite(full[i, keep])], 0.1) for i in range(3)])


# ----------------------------------------------------------------------------- descriptors
def test_rasteriser_matches_a_per_pixel_oracle():
    rng = np.random.default_rng(7)
    res = 48
    tri = rng.random((1, 40, 3, 2)) * res
    tri[0, 20:] = tri[0, 20:, :1] + rng.random((20, 3, 2)) * 3  # small ones too
    img = D.rasterize_silhouettes(tri, res)[0]
    yy, xx = np.mgrid[0:res, 0:res] + 0.5
    oracle = np.zeros((res, res), bool)
    for a, b, c in tri[0]:
        def edge(p, q):
            return (q[0] - p[0]) * (yy - p[1]) - (q[1] - p[1]) * (xx - p[0])
        e = np.stack([edge(a, b), edge(b, c), edge(c, a)])
        oracle |= (e >= 0).all(0) | (e <= 0).all(0)
        for p in (a, b, c):
            oracle[min(int(p[1]), res - 1), min(int(p[0]), res - 1)] = True
    assert (img != oracle).mean() < 0.003


def test_silhouette_features_match_their_definitions():
    rng = np.random.default_rng(3)
    res = 32
    sil = rng.random((5, res, res)) < 0.4
    sil[0] = False                                   # an empty view has zero features
    sil[1] = False
    sil[1, 10:20, 8:24] = True
    sil[2] = False                                   # one pixel: its bin's radius is the pixel's outer edge
    sil[2, 5, 7] = True
    zern = D.zernike_features(sil)
    flat = sil.reshape(5, -1).astype(float)
    area = flat.sum(1, keepdims=True) * (2.0 / res) ** 2 / np.pi
    assert np.allclose(zern, np.abs(flat @ D.zernike_basis(res).T) / np.maximum(area, 1e-12), rtol=1e-12, atol=0)
    # the centroid-distance signature, one pixel at a time
    four = D.fourier_features(sil)
    for v in range(5):
        signature = np.zeros(D.N_ANGLE_BINS)
        r, c = np.nonzero(sil[v])
        x, y = (c + 0.5) / (res / 2) - 1, 1 - (r + 0.5) / (res / 2)
        for xi, yi in zip(x, y):
            dx, dy = xi - x.mean(), yi - y.mean()
            b = int((np.arctan2(dy, dx) + np.pi) / (2 * np.pi) * D.N_ANGLE_BINS) % D.N_ANGLE_BINS
            signature[b] = max(signature[b], np.hypot(dx, dy) + 1 / res)
        spectrum = np.abs(np.fft.rfft(signature))
        assert np.allclose(four[v], spectrum[1:D.N_FOURIER + 1] / max(spectrum[0], 1e-12), rtol=1e-9, atol=1e-12)
    assert not zern[0].any() and not four[0].any()


def test_many_shapes_described_together_match_each_described_alone():
    # more silhouettes than one chunk, so that they are split over chunks and threads
    rng = np.random.default_rng(5)
    meshes = [trimesh.creation.box(rng.random(3) + 0.1) for _ in range(D.IMAGE_CHUNK // D.N_VIEWS + 4)]
    for m in meshes[::3]:
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    frames = [pca_frame(m.vertices) for m in meshes]
    together = D.light_fields([(m.vertices, m.faces) for m in meshes], np.stack([f.center for f in frames]),
                              np.stack([f.axes for f in frames]))
    alone = np.stack([D.light_field(m.vertices, m.faces, f.center, f.axes) for m, f in zip(meshes, frames)])
    assert together.shape == (len(meshes), D.PART_DIM - 3)
    assert np.allclose(together, alone, rtol=1e-12, atol=1e-12)
    # the shapes' vertices are described together: a face index past its own shape's is an error
    bad = [(m.vertices, m.faces) for m in meshes[:2]]
    bad[0] = (bad[0][0], np.vstack([bad[0][1], [0, 1, len(bad[0][0])]]))
    with pytest.raises(ValueError, match="shape 0: face indices"):
        D.light_fields(bad, np.stack([f.center for f in frames[:2]]), np.stack([f.axes for f in frames[:2]]))


def _frame_descriptor(mesh, diag):
    pts = trimesh.sample.sample_surface_even(mesh, 3000, seed=0)[0]
    fr = pca_frame(pts, center=mesh.center_mass if mesh.is_volume else pts.mean(0))
    return D.part_descriptor(mesh.vertices, mesh.faces, fr.center, fr.axes, diag)


def test_descriptor_is_invariant_to_pose_and_separates_shapes():
    box = trimesh.creation.box([0.6, 0.3, 0.1])
    moved = box.copy()
    moved.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(8).random(3)))
    moved.apply_translation([3.0, -1.0, 2.0])
    a, b = _frame_descriptor(box, 1.0), _frame_descriptor(moved, 1.0)
    cyl = _frame_descriptor(trimesh.creation.cylinder(0.2, 0.6, sections=32), 1.0)
    sphere = _frame_descriptor(trimesh.creation.icosphere(3, 0.3), 1.0)
    same = np.abs(a - b).sum()
    assert same < 3.0
    assert np.abs(a - cyl).sum() > 5 * same and np.abs(a - sphere).sum() > 5 * same
    # scaling the whole object with its diagonal keeps the descriptor; the extents are size-aware
    big = box.copy()
    big.apply_scale(2.0)
    assert np.abs(_frame_descriptor(big, 2.0) - a).sum() < 3.0
    assert np.abs(_frame_descriptor(big, 1.0)[-3:] - a[-3:]).sum() > 5.0
    assert a.shape == (D.PART_DIM,) and np.isfinite(a).all()


# ----------------------------------------------------------------------------- memex and views
def test_memex_is_saved_and_rebuilt_when_the_corpus_changes(proc, tmp_path):
    corpus = proc["corpus"]
    assert memex_path(corpus.root).is_file()
    again, rebuilt = load_or_build_memex(corpus)
    assert not rebuilt and again.key == proc["memex"].key
    # another corpus: adding a shape changes the key
    generate_corpus(tmp_path / "m", per_category=1, categories=("chair", "table"), exploded=())
    analyze_paths([tmp_path / "m"], tmp_path / "c", workers=1)
    c2 = Corpus(tmp_path / "c")
    first, r1 = load_or_build_memex(c2)
    scene, truth = make_shape("vehicle", 0)
    write_fixture(scene, truth, tmp_path / "m" / "vehicle" / "car.glb")
    analyze_paths([tmp_path / "m"], tmp_path / "c", workers=1)
    second, r2 = load_or_build_memex(c2)
    assert r1 and r2 and first.key != second.key and second.n_objects == first.n_objects + 1


def test_leave_one_out_removes_the_object_everywhere(proc):
    m = proc["memex"]
    o = 0
    db = database_view(m, exclude=[o])
    assert not np.isin(db.parts, m.parts_of(o)).any()
    assert o not in set(db.objects.tolist())
    assert not np.isin(m.part_object[m.contact_pairs[db.contacts, 0]], [o]).any()
    assert not np.isin(m.part_object[db.candidates], [o]).any()
    full = database_view(m)
    assert len(full.parts) > len(db.parts)


def test_material_transfer_uses_only_the_source_objects_materials(proc):
    m = proc["memex"]
    source = next(n for n in m.object_names if n.startswith("vehicle"))
    o = m.object_index(source)
    src_vectors = m.part_vectors[m.parts_of(o)]
    queries = [proc["car_record"], memex_record(m, m.object_index(next(n for n in m.object_names
                                                                      if n.startswith("chair"))))]
    sessions = transfer_materials(m, source, queries)
    for s in sessions:
        chosen = s.factors.candidate_vectors[s.assignment()]
        assert all(np.abs(src_vectors - c).sum(1).min() < 1e-9 for c in chosen)


# ----------------------------------------------------------------------------- bad input
def test_one_part_and_no_contact_queries_get_finite_results(proc, tmp_path):
    db = database_view(proc["memex"])
    scene, truth = make_shape("vase", 0)
    vase = describe_analysis(analyze_shape(load_shape(write_fixture(scene, truth, tmp_path / "vase.glb"))))
    s = MaterialSession.from_record(vase, db)
    assert s.n_parts == 1 and np.isfinite(s.marginals).all() and np.isclose(s.marginals.sum(), 1.0)
    scene, truth = make_shape("chair", 3, exploded=True)
    exploded = describe_analysis(analyze_shape(load_shape(write_fixture(scene, truth, tmp_path / "ex.glb"))))
    s = MaterialSession.from_record(exploded, db)
    assert not s.factors.graph.is_contact.any()
    assert np.isfinite(s.marginals).all() and np.allclose(s.marginals.sum(1), 1.0)


def test_parts_unlike_anything_get_flat_probabilities(proc):
    db = database_view(proc["memex"])
    rec = proc["car_record"]
    rng = np.random.default_rng(9)
    alien = replace(rec, part_descriptors=(1e4 * rng.random(rec.part_descriptors.shape)).astype(np.float32),
                    contact_pairs=np.zeros((0, 2), np.int64), contact_gap=np.zeros(0))
    s = MaterialSession.from_record(alien, db)
    C = s.factors.n_candidates
    assert np.isfinite(s.marginals).all()
    assert s.marginals.max() < 1.5 / C  # flat, not decided by the least-unlike part
    # identical alien parts (all linked by similar-shape edges) stay flat too: psi_s is balanced
    same = replace(alien, part_descriptors=np.full_like(rec.part_descriptors, 1e4))
    s = MaterialSession.from_record(same, db)
    assert s.factors.graph.is_similar.all() and s.marginals.max() < 1.5 / C


def test_materials_free_database_is_a_clear_error(tmp_path):
    shape = load_shape(write_fixture(*make_shape("table", 0), tmp_path / "t.glb"))
    # STL carries no materials: every part gets the default material
    (tmp_path / "plain").mkdir()
    mesh = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces) for p in shape.parts])
    mesh.export(tmp_path / "plain" / "table.stl")
    analyze_paths([tmp_path / "plain"], tmp_path / "corpus", workers=1)
    with pytest.raises(MemexError, match=str(tmp_path / "corpus")):
        load_or_build_memex(Corpus(tmp_path / "corpus"))
    r = runner.invoke(app, ["build", "--corpus", str(tmp_path / "corpus")])
    assert r.exit_code == 1 and "material" in r.output
    empty = tmp_path / "empty"
    Corpus(empty).create()
    r = runner.invoke(app, ["assign", str(tmp_path / "t.glb"), "--corpus", str(empty), "-o", str(tmp_path / "o.glb")])
    assert r.exit_code == 1 and "no analysed shapes" in r.output


# ----------------------------------------------------------------------------- CLI end to end
def test_cli_build_assign_suggest_eval(proc, tmp_path):
    corpus = str(proc["corpus"].root)
    r = runner.invoke(app, ["build", "--corpus", corpus, "--json"])
    assert r.exit_code == 0, r.output
    b = json.loads(r.stdout)
    assert b["version"] == 1 and b["rebuilt"] is False and b["objects"] == proc["memex"].n_objects
    out = tmp_path / "car.glb"
    r = runner.invoke(app, ["assign", str(proc["car_path"]), "--corpus", corpus, "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    a = json.loads(r.stdout)
    assert a["version"] == 1 and len(a["assignment"]) == len(proc["car"].parts)
    result = load_shape(out)
    assert len(result.parts) == len(proc["car"].parts) and len(result.materials) >= 2
    names = {p["part"]: p["material"] for p in a["assignment"]}
    assert names["wheel_0_left"] == names["wheel_0_right"]
    swatches = tmp_path / "sw.png"
    r = runner.invoke(app, ["suggest", str(proc["car_path"]), "--corpus", corpus, "--part", "wheel_0_right",
                            "--fix", "wheel_0_left=0", "--top", "3", "-o", str(swatches), "--json"])
    assert r.exit_code == 0, r.output
    sg = json.loads(r.stdout)
    assert len(sg["suggestions"]) == 3 and sg["suggestions"][0]["candidate"] == 0 and swatches.is_file()
    assert sg["fixed"] == {"wheel_0_left": sg["suggestions"][0]["name"]}
    r = runner.invoke(app, ["suggest", str(proc["car_path"]), "--corpus", corpus, "--part", "nosuchpart"])
    assert r.exit_code == 2 and "nosuchpart" in r.output
    # a file that is itself in the corpus is left out of its own database
    member = proc["root"] / "models" / "vehicle" / "vehicle_00.glb"
    r = runner.invoke(app, ["assign", str(member), "--corpus", corpus, "-o", str(tmp_path / "m.glb"), "--json"])
    assert r.exit_code == 0, r.output
    assert any("left out of the database" in w for w in json.loads(r.stdout)["warnings"])
    r = runner.invoke(app, ["eval", "--corpus", corpus, "--limit", "3", "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout)
    assert ev["version"] == 1 and ev["objects"] == 3
    for method in ("full", "unary_only", "nearest_part", "similar_object", "most_frequent", "mean_colour"):
        metrics = ("error", "colour_error", "plausibility") if method == "mean_colour" else \
            ("error", "colour_error", "top1", "top5", "class_top1", "class_top3", "plausibility", "fixations")
        for metric in metrics:
            v = ev["methods"][method][metric]
            assert np.isfinite(v["mean"]) and v["ci95"][0] <= v["mean"] + 1e-12 <= v["ci95"][1] + 2e-12
    assert ev["methods"]["mean_colour"]["top1"]["mean"] is None
    assert all(0.0 <= ev["methods"][m]["plausibility"]["mean"] <= 1.0 for m in ev["methods"])
    assert ev["bp_converged"] == 3 and ev["bp_iterations"]["max"] >= 1
    assert all(0.0 <= r["novelty_percentile"] <= 100.0 for r in ev["per_object"])
    assert ev["novelty"]["novel_objects"] + ev["novelty"]["familiar_objects"] == 3


def test_a_query_unlike_every_database_object_is_reported_as_a_guess(proc, tmp_path):
    memex = proc["memex"]
    car = object_novelty(memex, proc["car_record"].object_descriptor)
    assert not car.novel and car.nearest.startswith("vehicle/")
    # a lamp against vehicles, chairs, tables and robots: farther from them than any of them
    # is from its own nearest
    lamp = write_fixture(*make_shape("lamp", 7), tmp_path / "lamp.glb")
    corpus = str(proc["corpus"].root)
    for query, novel in ((lamp, True), (proc["car_path"], False)):
        r = runner.invoke(app, ["assign", str(query), "--corpus", corpus, "-o", str(tmp_path / "out.glb"), "--json"])
        assert r.exit_code == 0, r.output
        a = json.loads(r.stdout)
        assert a["novelty"]["novel"] is novel and (a["novelty"]["percentile"] == 100.0) is novel
        assert any("unlike every object in the material database" in w for w in a["warnings"]) is novel
    r = runner.invoke(app, ["assign", str(lamp), "--corpus", corpus, "-o", str(tmp_path / "out.glb")])
    assert r.exit_code == 0 and "guesses" in r.output


def test_demo_writes_before_after_and_the_fixation_suggestions(tmp_path):
    from vizcraft.materials.demo import run_materials_demo

    out = run_materials_demo(tmp_path / "demo")
    for key in ("before", "after", "assigned", "suggest_before", "suggest_after", "suggestions"):
        assert (tmp_path / "demo" / out[key].split("/")[-1]).is_file()
    payload = json.loads((tmp_path / "demo" / "suggestions.json").read_text())
    assert payload["version"] == 1
    # the wheel next to the fixed one follows it
    assert payload["after"][0]["name"] == payload["fixed_to"] != payload["before"][0]["name"]
    assert payload["part"] in payload["changed_parts"]


def _mismatched_pairwise(factors):
    """Break the pairwise terms on purpose: every pairwise table gets its columns permuted.

    ``psi'(a, b) = psi(a, pi(b))`` for a fixed derangement ``pi``: the contact and
    similar-shape factors keep their strength but now favour pairs of materials that do
    not go together (a wheel's tyre next to a wooden rim; similar parts in different materials).
    """
    pairwise, similar = factors.pairwise_potentials, factors.similar_potential
    pi = np.roll(np.arange(factors.n_candidates), factors.n_candidates // 2)

    def broken_similar():
        return similar()[:, pi]

    def broken_pairwise(which=None):
        factors.similar_potential = similar          # a factor is permuted once, as a whole
        try:
            return pairwise(which)[:, :, pi]
        finally:
            factors.similar_potential = broken_similar

    factors.pairwise_potentials, factors.similar_potential = broken_pairwise, broken_similar


def test_breaking_the_pairwise_terms_lowers_class_accuracy(proc):
    good = evaluate(proc["memex"], simulate_user=False)
    bad = evaluate(proc["memex"], simulate_user=False, factor_hook=_mismatched_pairwise)
    g, b = good["methods"]["full"], bad["methods"]["full"]
    # the unary-only baseline does not see the pairwise terms: the same either way
    assert bad["methods"]["unary_only"]["class_top1"] == good["methods"]["unary_only"]["class_top1"]
    assert b["class_top1"]["mean"] < g["class_top1"]["mean"] - 0.1
    assert b["top1"]["mean"] < g["top1"]["mean"]
