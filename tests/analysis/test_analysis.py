import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vizcraft.analysis import AnalysisSettings, ShapeAnalysis, analyze_shape, detect_symmetry
from vizcraft.analysis.symmetry import rotation_matrix
from vizcraft.geometry.frames import pca_frame
from vizcraft.geometry.sampling import sample_parts

from tests.helpers import box_part, make_shape, simple_chair


def pair_set(pairs):
    return {tuple(sorted(map(int, p))) for p in pairs}


def test_samples_are_blue_noise_and_cover_every_part():
    shape = simple_chair()
    spacing = 0.02
    s = sample_parts(shape.parts, spacing, min_per_part=24, seed=3)
    assert len(s.offsets) == len(shape.parts) + 1
    for i in range(len(shape.parts)):
        pts = s.of_part(i)
        assert len(pts) >= 24
        d, _ = cKDTree(pts).query(pts, k=2)
        if len(pts) > 100:
            assert np.median(d[:, 1]) >= 0.8 * spacing  # no clumps
    again = sample_parts(shape.parts, spacing, min_per_part=24, seed=3)
    assert np.array_equal(s.points, again.points)


def test_chair_contacts_symmetry_and_hierarchy(chair):
    a = analyze_shape(chair)
    names = [p.name for p in a.parts]
    contacts = pair_set(a.contact_pairs())
    seat = names.index("seat")
    expected = {tuple(sorted((seat, names.index(n)))) for n in names if n.startswith("leg")}
    expected.add(tuple(sorted((seat, names.index("back")))))
    assert contacts == expected
    sym = a.symmetry
    assert sym.kind == "reflection"
    angle = np.degrees(np.arccos(min(1.0, abs(sym.normal @ np.array([1.0, 0, 0])))))
    assert angle < 1.0
    assert abs(sym.point @ sym.normal) < 1e-3
    # hierarchy: nested, every node contact-connected, finest level is single parts
    assert a.hierarchy.depth >= 3
    contact_edges = a.contact_pairs()
    for node in a.hierarchy.nodes:
        if node.parent >= 0:
            assert set(node.parts) <= set(a.hierarchy.nodes[node.parent].parts)
        if node.level > 0 and len(node.parts) > 1:
            idx = {p: k for k, p in enumerate(node.parts)}
            e = [(idx[i], idx[j]) for i, j in contact_edges if i in idx and j in idx]
            g = coo_matrix((np.ones(len(e)), tuple(np.array(e).T)), shape=(len(idx),) * 2) if e else None
            assert g is not None and connected_components(g, directed=False)[0] == 1, node
    finest = a.hierarchy.level(a.hierarchy.depth - 1)
    assert sorted(len(n.parts) for n in finest) == [1] * len(a.parts)
    # mirrored legs are partners on the finest level
    legs = {names[n.parts[0]]: n for n in finest}
    assert legs["leg_-1_-1"].partner == legs["leg_1_-1"].id
    assert legs["leg_-1_-1"].group == legs["leg_1_-1"].group


def test_gap_is_not_a_contact_and_point_to_triangle_beats_sample_to_sample():
    # a small box resting on a big plate: its samples are sparse relative to the plate's
    plate = box_part("plate", [0, 0, 0], [1.0, 0.02, 1.0])
    cube = box_part("cube", [0.013, 0.02, 0.007], [0.02, 0.02, 0.02])
    floating = box_part("floating", [0.3, 0.2, 0.3], [0.05, 0.05, 0.05])
    a = analyze_shape(make_shape([plate, cube, floating]), AnalysisSettings(spacing=0.03))
    assert pair_set(a.contact_pairs()) == {(0, 1)}
    k = [tuple(p) for p in a.contacts.pairs.tolist()].index((0, 1))
    assert a.contacts.distance[k] < 1e-6
    pts, other, part = a.contacts.points_of(k, threshold=1e-6)
    assert len(pts) > 0 and np.allclose(pts, other, atol=1e-6)
    # sample-to-sample distance alone would see a gap well above the 0.1 % threshold
    plate_s, cube_s = a.samples.of_part(0), a.samples.of_part(1)
    d, _ = cKDTree(plate_s).query(cube_s)
    assert d.min() > 0.001 * a.diagonal
    assert any("touch nothing" in w for w in a.warnings)


def row_with_offsets(n=5, pitch=1.0):
    parts = []
    for i in range(n):
        parts.append(box_part(f"big{i}", [i * pitch, 0, 0], [0.4, 0.4, 0.4]))
        parts.append(box_part(f"small{i}", [i * pitch + 0.3, 0.5, 0], [0.1, 0.2, 0.15]))
    return parts


def test_translation_found_for_repeated_parts():
    parts = row_with_offsets()
    centers = np.array([p.vertices.mean(0) for p in parts])
    sv = np.array([pca_frame(p.vertices).singular_values for p in parts])
    sym = detect_symmetry(centers, sv)
    assert sym.kind == "translation"
    assert np.allclose(np.abs(sym.offset), [1.0, 0, 0], atol=1e-6)


def test_rotation_found_for_chiral_radial_parts():
    parts = [box_part("hub", [0, 0, 0], [0.2, 0.2, 0.2])]
    for i in range(5):
        R = rotation_matrix([0, 1, 0], np.radians(72 * i))
        arm = R @ np.array([1.0, 0, 0])
        tip = R @ (rotation_matrix([0, 1, 0], np.radians(15)) @ np.array([1.6, 0, 0]))
        parts.append(box_part(f"arm{i}", arm, [0.6, 0.1, 0.2], rotation=R))
        parts.append(box_part(f"tip{i}", tip, [0.1, 0.1, 0.1], rotation=R))
    centers = np.array([p.vertices.mean(0) for p in parts])
    sv = np.array([pca_frame(p.vertices).singular_values for p in parts])
    sym = detect_symmetry(centers, sv)
    assert sym.kind == "rotation"
    assert abs(abs(sym.axis @ np.array([0, 1.0, 0])) - 1) < 1e-6
    assert np.degrees(sym.angle) == pytest.approx(72.0, abs=0.5)


def test_no_symmetry_and_single_part_fallbacks():
    rng = np.random.default_rng(1)
    parts = [box_part(f"p{i}", rng.random(3) * 3, rng.random(3) * 0.5 + 0.1) for i in range(6)]
    a = analyze_shape(make_shape(parts))
    assert a.symmetry.kind == "none"
    single = analyze_shape(make_shape([box_part("only", [0, 0, 0], [1, 2, 3])]))
    assert single.hierarchy.depth == 1 and len(single.contacts.pairs) == 0
    assert any("single part" in w for w in single.warnings)


def test_analysis_serialises_losslessly(chair):
    a = analyze_shape(chair)
    b = ShapeAnalysis.from_bytes(a.to_bytes())
    assert b.summary() == a.summary()
    assert np.array_equal(a.samples.points, b.samples.points)
    assert np.array_equal(a.contacts.pairs, b.contacts.pairs)
    assert [n.parts for n in a.hierarchy.nodes] == [n.parts for n in b.hierarchy.nodes]
    assert b.materials == a.materials
