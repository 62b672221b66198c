"""Tests for vizcraft.synthetic: procedural multi-part shapes and their known answers.

The truths are checked geometrically, independently of how the generator built them:

* contacts: for every pair of parts, a lower bound on their distance (separation of the
  convex hulls via the Minkowski difference; exact penetration depth for convex parts)
  and, for listed contacts, an upper bound from vertices and surface samples of one part
  projected onto the other;
* symmetry: part centres and PCA singular values from exact surface moments, then
  exhaustive candidate transforms (every bisector plane of two similar parts, every
  plane through three centres, every translation between two similar parts).
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from vizcraft.synthetic import (
    CATEGORIES,
    MATERIAL_SPECS,
    MIN_GAP_FRACTION,
    SUPPORT_THRESHOLD,
    FixtureTruth,
    fixture_corpus_truth,
    generate_corpus,
    make_shape,
    write_fixture,
)

SEEDS = (0, 1)
TOUCH_FRACTION = 1e-6  # touching parts: distance and penetration below this x diagonal
WELD_FRACTION = 1e-4  # vertices of different parts stay farther apart than this x diagonal
EXACT_POSITION = 1e-6  # "maps onto" for supporting parts (fraction of diagonal)
EXACT_SPREAD = 1e-6  # "equal PCA singular values" for supporting parts (relative)
LOOSE_POSITION = 0.01  # a lenient detector: centres within 1 % of the diagonal match ...
LOOSE_SPREAD = 0.10  # ... and singular values within 10 % count as similar

CASES = [(category, seed) for category in CATEGORIES for seed in SEEDS]
EXPLODED_CASES = [("chair", 0), ("robot", 1), ("fan", 0), ("stairs", 0), ("table", 1), ("vehicle", 0)]


@pytest.fixture(scope="module")
def shapes():
    """Cache of (scene, truth) per (category, seed, exploded)."""
    cache = {}

    def get(category, seed, exploded=False):
        key = (category, seed, exploded)
        if key not in cache:
            cache[key] = make_shape(category, seed, exploded=exploded)
        return cache[key]

    return get


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def world_meshes(scene: trimesh.Scene, names) -> list[trimesh.Trimesh]:
    """World-space copy of the geometry at each named node, in ``names`` order."""
    meshes = []
    for name in names:
        transform, geometry_name = scene.graph[name]
        mesh = scene.geometry[geometry_name].copy()
        mesh.apply_transform(transform)
        meshes.append(mesh)
    return meshes


def bbox_diagonal(meshes) -> float:
    bounds = np.array([m.bounds for m in meshes])
    return float(np.linalg.norm(bounds[:, 1].max(axis=0) - bounds[:, 0].min(axis=0)))


def surface_moments(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface centroid and descending PCA singular values (exact)."""
    tri = mesh.triangles
    area = mesh.area_faces
    centroid = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / area.sum()
    rel = tri - centroid
    s = rel.sum(axis=1)
    moment = np.einsum("t,tki,tkj->ij", area, rel, rel) + np.einsum("t,ti,tj->ij", area, s, s)
    values = np.linalg.eigvalsh(moment / (12.0 * area.sum()))[::-1]
    return centroid, np.sqrt(np.clip(values, 0.0, None))


def part_statistics(meshes):
    stats = [surface_moments(m) for m in meshes]
    return np.array([c for c, _ in stats]), np.array([s for _, s in stats])


def spread_difference(spreads: np.ndarray) -> np.ndarray:
    """Pairwise ||s_i - s_j|| / max(||s_i||, ||s_j||) of singular-value vectors."""
    norms = np.linalg.norm(spreads, axis=1)
    diff = np.linalg.norm(spreads[:, None] - spreads[None], axis=2)
    return diff / np.maximum(norms[:, None], norms[None])


def support_fractions(mapped: np.ndarray, centres: np.ndarray, similar: np.ndarray, tol: float) -> np.ndarray:
    """mapped (m, n, 3) centres under m transforms -> fraction of supporting parts per transform."""
    dist = np.linalg.norm(mapped[:, :, None, :] - centres[None, None, :, :], axis=3)
    return np.mean(np.any((dist <= tol) & similar[None], axis=2), axis=1)


def reflect(centres: np.ndarray, normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Reflect centres (n, 3) in m planes -> (m, n, 3)."""
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    signed = np.einsum("mnk,mk->mn", centres[None] - points[:, None], normals)
    return centres[None] - 2.0 * signed[:, :, None] * normals[:, None, :]


def bisector_planes(centres, similar, min_separation):
    """Perpendicular bisector planes of every pair of similar parts (normals, points)."""
    i, j = np.nonzero(np.triu(similar, 1))
    separation = np.linalg.norm(centres[j] - centres[i], axis=1)
    keep = separation > min_separation
    i, j = i[keep], j[keep]
    return centres[j] - centres[i], (centres[i] + centres[j]) / 2.0


def coplanar_planes(centres: np.ndarray, tol: float):
    """Planes through every three centres: (unit normals, points, fraction of centres
    within tol/2 of the plane); those parts map onto themselves under that reflection."""
    n = len(centres)
    triples = np.array(list(itertools.combinations(range(n), 3)))
    if len(triples) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    a, b, c = (centres[triples[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-9
    normals, a = normals[keep] / length[keep, None], a[keep]
    distance = np.abs(np.einsum("mk,mnk->mn", normals, centres[None] - a[:, None]))
    return normals, a, (distance <= tol / 2.0).mean(axis=1)


def coplanar_support(centres: np.ndarray, tol: float) -> float:
    """Largest fraction of centres on one plane through three of them (1.0 for < 4 parts)."""
    if len(centres) < 4:
        return 1.0
    return float(coplanar_planes(centres, tol)[2].max(initial=0.0))


def is_same_plane(normals, points, normal, point, tol) -> np.ndarray:
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return (np.abs(unit @ normal) > 1 - 1e-6) & (np.abs((points - point) @ normal) <= tol)


def best_reflection(centres, spreads, diag, position=LOOSE_POSITION, spread=LOOSE_SPREAD):
    """(normals, points, supports) of all bisector candidates under a lenient matcher."""
    similar = spread_difference(spreads) <= spread
    tol = position * diag
    normals, points = bisector_planes(centres, similar, tol)
    if len(normals) == 0:
        return normals, points, np.zeros(0)
    return normals, points, support_fractions(reflect(centres, normals, points), centres, similar, tol)


def translation_candidates(centres, spreads, diag, position=LOOSE_POSITION, spread=LOOSE_SPREAD):
    similar = spread_difference(spreads) <= spread
    np.fill_diagonal(similar, True)
    i, j = np.nonzero(similar & ~np.eye(len(centres), dtype=bool))
    offsets = centres[j] - centres[i]
    keep = np.linalg.norm(offsets, axis=1) > position * diag
    offsets = offsets[keep]
    if len(offsets) == 0:
        return offsets, np.zeros(0)
    mapped = centres[None] + offsets[:, None]
    return offsets, support_fractions(mapped, centres, similar, position * diag)


def exact_support(truth: FixtureTruth, centres, spreads, diag) -> float:
    similar = spread_difference(spreads) <= EXACT_SPREAD
    sym = truth.symmetry
    if sym["type"] == "reflection":
        mapped = reflect(centres, np.array([sym["normal"]], float), np.array([sym["point"]], float))
    elif sym["type"] == "translation":
        mapped = centres[None] + np.array(sym["offset"], float)
    elif sym["type"] == "rotation":
        rotation = trimesh.transformations.rotation_matrix(
            np.radians(sym["angle_deg"]), sym["axis"], sym["center"]
        )
        mapped = trimesh.transform_points(centres, rotation)[None]
    else:
        raise AssertionError("no transform")
    return float(support_fractions(mapped, centres, similar, EXACT_POSITION * diag)[0])


def hull_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Signed lower bound on the distance between the convex hulls of point sets a, b;
    negative values are minus the penetration depth (exact for convex parts)."""
    difference = (a[:, None, :] - b[None, :, :]).reshape(-1, 3)
    return float(ConvexHull(difference).equations[:, 3].max())


def aabb_gap(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Lower bound on the distance between two meshes from their bounding boxes."""
    separation = np.maximum(a.bounds[0] - b.bounds[1], b.bounds[0] - a.bounds[1])
    return float(np.linalg.norm(np.clip(separation, 0.0, None)))


def touching_distance(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Upper bound on the distance: vertices + surface samples of each onto the other."""
    best = np.inf
    for source, target in ((a, b), (b, a)):
        samples, _ = trimesh.sample.sample_surface(source, 400, seed=7)
        points = np.concatenate([source.vertices, samples])
        _, distance, _ = trimesh.proximity.closest_point(target, points)
        best = min(best, float(distance.min()))
    return best


def check_contacts(scene, truth):
    """Assert the truth lists exactly the touching pairs; others are >= 2 % diag apart."""
    meshes = world_meshes(scene, truth.part_names)
    diag = bbox_diagonal(meshes)
    hull_points = [m.vertices[ConvexHull(m.vertices).vertices] for m in meshes]
    listed = {frozenset(pair) for pair in truth.contacts}
    problems = []
    for (i, a), (j, b) in itertools.combinations(enumerate(meshes), 2):
        names = frozenset((truth.part_names[i], truth.part_names[j]))
        if names in listed:
            upper = touching_distance(a, b)
            gap = hull_gap(hull_points[i], hull_points[j])
            if upper > TOUCH_FRACTION * diag or gap < -TOUCH_FRACTION * diag:
                problems.append((sorted(names), "listed contact", upper, gap))
        elif aabb_gap(a, b) < MIN_GAP_FRACTION * diag:
            gap = hull_gap(hull_points[i], hull_points[j])
            if gap < MIN_GAP_FRACTION * diag:
                problems.append((sorted(names), "gap too small", gap, MIN_GAP_FRACTION * diag))
    assert not problems, problems


def check_symmetry(scene, truth, position=LOOSE_POSITION, spread=LOOSE_SPREAD):
    """Assert the stated symmetry is what a reflection->translation->rotation detector finds.

    ``position`` (fraction of the diagonal) and ``spread`` (relative) are the lenient
    matching tolerances under which every competing transform must stay below 80 %.
    """
    meshes = world_meshes(scene, truth.part_names)
    diag = bbox_diagonal(meshes)
    centres, spreads = part_statistics(meshes)
    kind = truth.symmetry["type"]
    n = len(meshes)

    if kind == "none":
        if n >= 2:
            difference = spread_difference(spreads)
            np.fill_diagonal(difference, np.inf)
            assert difference.min() > spread, "parts of a 'none' shape must all differ in size"
            assert coplanar_support(centres, position * diag) < SUPPORT_THRESHOLD
        return

    support = exact_support(truth, centres, spreads, diag)
    assert support >= SUPPORT_THRESHOLD
    assert support == pytest.approx(truth.symmetry["support"], abs=1e-6)

    normals, points, reflection_support = best_reflection(centres, spreads, diag, position, spread)
    winners = reflection_support >= SUPPORT_THRESHOLD
    if kind == "reflection":
        normal = np.array(truth.symmetry["normal"], float)
        normal /= np.linalg.norm(normal)
        point = np.array(truth.symmetry["point"], float)
        tol = position * diag
        same = is_same_plane(normals[winners], points[winners], normal, point, tol)
        assert np.all(same), "another mirror plane reaches 80 %"
        plane_normals, plane_points, on_plane = coplanar_planes(centres, tol)
        crowded = on_plane >= SUPPORT_THRESHOLD
        assert np.all(is_same_plane(plane_normals[crowded], plane_points[crowded], normal, point, tol)), (
            "80 % of the centres lie on a plane other than the mirror plane"
        )
        return

    assert not np.any(winners), f"a mirror plane reaches {reflection_support.max():.2f}"
    coplanar = coplanar_support(centres, position * diag)
    assert coplanar < SUPPORT_THRESHOLD, f"{coplanar:.2f} of the centres lie on one plane"
    offsets, translation_support = translation_candidates(centres, spreads, diag, position, spread)
    if kind == "translation":
        step = np.array(truth.symmetry["offset"], float)
        winners = offsets[translation_support >= SUPPORT_THRESHOLD]
        multiples = winners @ step / (step @ step)
        assert np.allclose(winners, np.round(multiples)[:, None] * step, atol=position * diag)
        return

    assert kind == "rotation"
    assert translation_support.max(initial=0.0) < SUPPORT_THRESHOLD
    axis = np.array(truth.symmetry["axis"], float)
    axis /= np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angles = np.radians(np.arange(0.0, 180.0, 0.25))
    plane_normals = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    plane_points = np.repeat(np.array([truth.symmetry["center"]], float), len(angles), axis=0)
    similar = spread_difference(spreads) <= spread
    through_axis = support_fractions(
        reflect(centres, plane_normals, plane_points), centres, similar, position * diag
    )
    assert through_axis.max() < SUPPORT_THRESHOLD


# --------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("category,seed", CASES)
def test_truth_matches_scene(shapes, category, seed):
    scene, truth = shapes(category, seed)
    assert truth.category == category and truth.name == f"{category}_{seed:02d}"
    assert len(truth.part_names) == len(set(truth.part_names)) == len(scene.geometry)
    assert sorted(scene.graph.nodes_geometry) == sorted(truth.part_names)
    assert len(truth.part_materials) == len(truth.part_names)
    for name, material in zip(truth.part_names, truth.part_materials):
        _, geometry_name = scene.graph[name]
        assert scene.geometry[geometry_name].visual.material.name == material
        assert material in MATERIAL_SPECS
    index = {name: i for i, name in enumerate(truth.part_names)}
    assert all(index[a] < index[b] for a, b in truth.contacts)
    assert len({frozenset(p) for p in truth.contacts}) == len(truth.contacts)
    bounds = np.array([g.bounds for g in world_meshes(scene, truth.part_names)])
    assert bounds[:, 0, 1].min() == pytest.approx(0.0, abs=1e-9), "shapes rest on y = 0"


@pytest.mark.parametrize("category,seed", CASES)
def test_parts_are_single_components_that_never_weld(shapes, category, seed):
    scene, truth = shapes(category, seed)
    meshes = world_meshes(scene, truth.part_names)
    diag = bbox_diagonal(meshes)
    for name, mesh in zip(truth.part_names, meshes):
        assert mesh.body_count == 1, name
        if len(meshes) > 1:
            assert mesh.is_convex, name
    labels = np.concatenate([np.full(len(m.vertices), i) for i, m in enumerate(meshes)])
    tree = cKDTree(np.concatenate([m.vertices for m in meshes]))
    pairs = tree.query_pairs(WELD_FRACTION * diag, output_type="ndarray")
    assert np.all(labels[pairs[:, 0]] == labels[pairs[:, 1]]), "parts share a vertex position"
    welded = trimesh.util.concatenate(meshes)
    welded.merge_vertices()
    assert welded.body_count == len(meshes)


@pytest.mark.parametrize("category,seed", CASES)
def test_contacts_are_exact_and_exhaustive(shapes, category, seed):
    scene, truth = shapes(category, seed)
    check_contacts(scene, truth)


@pytest.mark.parametrize("category,seed", CASES)
def test_symmetry_truth_holds_geometrically(shapes, category, seed):
    scene, truth = shapes(category, seed)
    check_symmetry(scene, truth)


EXPECTED_SYMMETRY = {
    "chair": "reflection", "table": "reflection", "shelf": "reflection", "robot": "reflection",
    "vehicle": "reflection", "stairs": "translation", "fan": "rotation", "lamp": "none", "vase": "none",
}


@pytest.mark.parametrize("category", CATEGORIES)
def test_expected_symmetry_type_per_category(shapes, category):
    assert shapes(category, 0)[1].symmetry["type"] == EXPECTED_SYMMETRY[category]


def test_fan_reflection_fails_for_every_plane_through_the_axis(shapes):
    # Redundant with check_symmetry but spelled out: no mirror through the axis maps 80 %.
    for seed in (0, 1, 2, 3):
        scene, truth = shapes("fan", seed)
        meshes = world_meshes(scene, truth.part_names)
        centres, spreads = part_statistics(meshes)
        blades = int(truth.metadata["options"]["blade_count"])
        angles = np.radians(np.arange(0.0, 180.0, 0.1))
        normals = np.stack([np.cos(angles), np.zeros_like(angles), np.sin(angles)], axis=1)
        points = np.repeat(np.array([truth.symmetry["center"]]), len(angles), axis=0)
        similar = spread_difference(spreads) <= LOOSE_SPREAD
        diag = bbox_diagonal(meshes)
        mirrored = reflect(centres, normals, points)
        best = support_fractions(mirrored, centres, similar, LOOSE_POSITION * diag).max()
        assert best == pytest.approx((5 + blades) / (5 + 2 * blades))
        assert best < SUPPORT_THRESHOLD


@pytest.mark.parametrize("category,seed", EXPLODED_CASES)
def test_exploded_views_have_no_contacts_and_keep_symmetry(shapes, category, seed):
    scene, truth = shapes(category, seed, exploded=True)
    assert truth.contacts == [] and truth.name == f"{category}_exploded_{seed:02d}"
    assert truth.symmetry["type"] == shapes(category, seed)[1].symmetry["type"]
    check_contacts(scene, truth)
    check_symmetry(scene, truth)


@pytest.mark.parametrize("category,seed", [("chair", 0), ("fan", 1), ("stairs", 1), ("vase", 0), ("lamp", 1)])
@pytest.mark.parametrize("local_frames", [False, True])
def test_glb_round_trip(tmp_path, category, seed, local_frames):
    scene, truth = make_shape(category, seed, local_frames=local_frames)
    path = write_fixture(scene, truth, tmp_path / f"{truth.name}.glb")
    assert path == tmp_path / f"{truth.name}.glb" and path.is_file()
    assert not list(tmp_path.glob("*.tmp")), "temporary files are cleaned up"
    sidecar = tmp_path / f"{truth.name}.truth.json"
    assert FixtureTruth.from_json(json.loads(sidecar.read_text())) == truth

    loaded = trimesh.load(path, force="scene")
    assert len(loaded.geometry) == len(truth.part_names)
    assert list(loaded.geometry) == truth.part_names
    assert sorted(loaded.graph.nodes_geometry) == sorted(truth.part_names)
    original = world_meshes(scene, truth.part_names)
    reloaded = world_meshes(loaded, truth.part_names)
    for name, material_name, before, after in zip(truth.part_names, truth.part_materials, original, reloaded):
        material = after.visual.material
        spec = MATERIAL_SPECS[material_name]
        assert material.name == material_name, name
        assert np.array_equal(np.asarray(material.baseColorFactor), np.array(spec["rgba"], np.uint8)), name
        assert material.metallicFactor == pytest.approx(spec["metallic"])
        assert material.roughnessFactor == pytest.approx(spec["roughness"])
        if spec["rgba"][3] < 255:
            assert material.alphaMode == "BLEND"
        assert len(after.vertices) == len(before.vertices) and len(after.faces) == len(before.faces)
        assert np.allclose(np.sort(after.vertices, axis=0), np.sort(before.vertices, axis=0), atol=1e-6), name


def test_materials_are_shared_named_pbr():
    scene, truth = make_shape("robot", 0)
    materials = [scene.geometry[scene.graph[n][1]].visual.material for n in truth.part_names]
    assert all(isinstance(m, trimesh.visual.material.PBRMaterial) for m in materials)
    assert len({id(m) for m in materials}) < len(materials), "parts share material objects"
    glass = [m for m in materials if m.name == "glass"]
    assert glass and all(m.baseColorFactor[3] < 255 and m.alphaMode == "BLEND" for m in glass)
    assert all(m.baseColorFactor.dtype == np.uint8 for m in materials)


def test_same_seed_same_bytes_and_seeds_vary():
    for category in CATEGORIES:
        first = make_shape(category, 3)[0].export(file_type="glb")
        second = make_shape(category, 3)[0].export(file_type="glb")
        other = make_shape(category, 4)[0].export(file_type="glb")
        assert first == second, category
        assert first != other, category


def test_seeds_vary_counts_within_plausible_ranges():
    seeds = range(12)
    wheels = {len([n for n in make_shape("vehicle", s)[1].part_names if n.startswith("wheel")]) for s in seeds}
    blades = {make_shape("fan", s)[1].metadata["options"]["blade_count"] for s in seeds}
    slats = {make_shape("chair", s)[1].metadata["options"]["slat_count"] for s in seeds}
    steps = {make_shape("stairs", s)[1].metadata["options"]["step_count"] for s in seeds}
    assert wheels == {4, 6} and len(blades) >= 3 and len(slats) >= 2 and len(steps) >= 2


HEIGHT_RANGES = {  # metres, bounding-box height
    "chair": (0.8, 1.1), "table": (0.7, 0.8), "shelf": (1.2, 2.1), "robot": (1.6, 2.1),
    "vehicle": (1.6, 2.3), "stairs": (2.5, 4.0), "fan": (0.4, 0.9), "lamp": (0.35, 0.5), "vase": (0.25, 0.4),
}


@pytest.mark.parametrize("category", CATEGORIES)
def test_realistic_sizes(category):
    low, high = HEIGHT_RANGES[category]
    for seed in range(4):
        truth = make_shape(category, seed)[1]
        height = truth.metadata["bbox_max"][1] - truth.metadata["bbox_min"][1]
        assert low <= height <= high, (category, seed, height)
    if category == "vehicle":
        assert 3.9 <= truth.metadata["bbox_max"][2] - truth.metadata["bbox_min"][2] <= 5.0


def test_option_overrides():
    assert make_shape("vehicle", 0, axle_count=3)[1].part_names.count("wheel_2_left") == 1
    assert make_shape("fan", 0, blade_count=5)[1].symmetry["angle_deg"] == pytest.approx(72.0)
    assert "backrest" in make_shape("chair", 0, slat_count=1)[1].part_names
    assert make_shape("stairs", 0, step_count=14)[1].part_names.count("tread_13") == 1
    with pytest.raises(ValueError):
        make_shape("spaceship", 0)


def test_generate_corpus_is_deterministic(tmp_path):
    first = generate_corpus(tmp_path / "a", per_category=1, seed=5)
    second = generate_corpus(tmp_path / "b", per_category=1, seed=5)
    relative = [p.relative_to(tmp_path / "a") for p in first]
    assert relative == [p.relative_to(tmp_path / "b") for p in second]
    assert len(first) == len(CATEGORIES) + 1  # + one exploded chair
    for rel in relative:
        assert rel.parts[0] == rel.name.split("_")[0]
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
        sidecar = rel.with_name(rel.stem + ".truth.json")
        assert (tmp_path / "a" / sidecar).read_bytes() == (tmp_path / "b" / sidecar).read_bytes()
    truths = fixture_corpus_truth(tmp_path / "a")
    assert sorted(truths) == sorted(p.stem for p in first)
    assert "chair_exploded_05" in truths and truths["chair_exploded_05"].contacts == []
    assert {t.category for t in truths.values()} == set(CATEGORIES)
