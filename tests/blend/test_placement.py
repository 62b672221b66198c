"""Placement of incoming parts (issue #27): rotations, per-axis scales and the inputs' own
overlaps in the interpenetration check."""

import numpy as np
import pytest
import trimesh

from vizcraft.analysis import analyze_shape
from vizcraft.blend import BlendSession
from vizcraft.blend.plausibility import _reference, check_interpenetration, placed_parts
from vizcraft.blend.synthesis import _rotations_between
from vizcraft.geometry import load_shape
from vizcraft.geometry.material import Material
from vizcraft.geometry.shape import Part, Shape
from vizcraft.synthetic import make_shape, write_fixture


@pytest.fixture(scope="module")
def furniture(tmp_path_factory):
    root = tmp_path_factory.mktemp("placement")
    out = {}
    for cat, seed in (("chair", 0), ("chair", 1), ("table", 0)):
        path = write_fixture(*make_shape(cat, seed), root / f"{cat}_{seed}.glb")
        out[f"{cat}_{seed}"] = analyze_shape(load_shape(path))
    return out


def test_rotations_between_take_each_vector_to_the_other():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(20, 3))
    v = u + 0.5 * rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    R = _rotations_between(u, v)
    assert np.allclose(np.einsum("nij,nj->ni", R, u), v, atol=1e-9)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)


def leg_node(session, name="leg_front_left"):
    return next(j for j in range(session.n) if any(session.source.parts[i].name == name for i in session.src_nodes[j]))


def test_snapped_part_fills_the_box_of_the_part_it_replaces(furniture):
    # chair_0's legs replaced by table_0's longer ones: each fitted into a chair leg's box
    s = BlendSession(furniture["chair_0"], furniture["table_0"], placement="snapped")
    leg = leg_node(s)
    sel = s.units == s.units[leg]
    assert sel.mean() <= 0.5
    R, scales, t = s.layout(sel)
    moved = s.place(leg, True, np.concatenate([s.to_blend(s.target.parts[i].vertices) for i in s.tgt_nodes[leg]]),
                    scales[leg][:, None] * R[leg], t[leg])
    lo, hi = moved.min(0), moved.max(0)
    want_lo, want_hi = s.src_box[leg]
    assert np.allclose(lo, want_lo, atol=1e-3 * s.source.diagonal) and np.allclose(hi, want_hi, atol=1e-3 * s.source.diagonal)
    # the source's own nodes keep their place
    stay = np.flatnonzero(~sel)
    assert np.allclose(scales[stay], 1.0) and np.allclose(t[stay], 0.0) and np.allclose(R[stay], np.eye(3))


def test_a_tilted_long_part_is_turned_and_the_checks_see_it_where_it_is_drawn(furniture):
    s = BlendSession(furniture["chair_1"], furniture["chair_0"], placement="interpolated", close_gaps=False)
    leg = leg_node(s)
    # the target's leg leans 20 degrees: interpolated halfway, an incoming leg turns by about 10
    c, sn = np.cos(np.radians(20)), np.sin(np.radians(20))
    s.tgt_axis[leg] = np.array([[1, 0, 0], [0, c, -sn], [0, sn, c]]) @ s.src_axis[leg]
    sel = s.units == s.units[leg]
    result = s.instantiate(sel)
    R = result.rotations[leg]
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert 3.0 < angle < 20.0, angle
    assert np.allclose(np.linalg.det(result.rotations), 1.0)
    # the checks place each part's samples with the same motion as the drawn mesh
    parts = placed_parts(s, result)
    assert len(parts) == len(result.shape.parts)
    for p in parts:
        mesh = trimesh.Trimesh(p.vertices, p.faces, process=False)
        _, d, _ = trimesh.proximity.closest_point(mesh, p.samples[:50])
        assert d.max() < 1e-6 * s.source.diagonal, p.name


def _box(name, centre, size, material):
    m = trimesh.creation.box(extents=size)
    return Part(name, np.asarray(m.vertices) + centre, np.asarray(m.faces), material, name)


def _lamp(name, shade_size):
    """A post standing on a base, a closed shade on top, a bulb inside the shade (metres)."""
    mats = [Material("metal", (0.5, 0.5, 0.5, 1.0)), Material("glass", (1.0, 1.0, 0.8, 1.0))]
    h = 1.0
    parts = [_box("base", (0, 0.025, 0), (0.4, 0.05, 0.4), 0),
             _box("post", (0, 0.05 + h / 2, 0), (0.04, h, 0.04), 0),
             _box("shade", (0, 0.05 + h + shade_size[1] / 2, 0), shade_size, 0),
             _box("bulb", (0, 0.05 + h + 0.06, 0), (0.08, 0.08, 0.08), 1)]
    return Shape(name, parts, mats)


def test_a_part_the_inputs_themselves_bury_may_stay_buried():
    # both lamps keep their bulb inside their shade: the source's bulb inside the target's
    # shade is the inputs' own design, not a blend's failure
    a = analyze_shape(_lamp("lamp_a", (0.3, 0.25, 0.3)))
    b = analyze_shape(_lamp("lamp_b", (0.36, 0.3, 0.36)))
    s = BlendSession(a, b, placement="moved")
    shade = next(j for j in range(s.n) if [a.parts[i].name for i in s.src_nodes[j]] == ["shade"])
    assert [b.parts[i].name for i in s.tgt_nodes[shade]] == ["shade"]
    bulb = next(j for j in range(s.n) if "bulb" in [a.parts[i].name for i in s.src_nodes[j]])
    if bulb == shade:
        pytest.skip("the hierarchy put the bulb and the shade in one node")
    result = s.brush([shade])
    check = check_interpenetration(s, result)
    assert check.passed, check.to_dict()
    # without the inputs' own burying, the source's bulb inside the target's shade would fail
    ref = _reference(s)
    ref.allowance = lambda session, p, tol: 0.0
    assert not check_interpenetration(s, result).passed


def test_a_run_of_failing_prefixes_shows_a_passing_mixture_rather_than_an_input(furniture):
    s = BlendSession(furniture["chair_0"], furniture["chair_1"], plausible=False)
    n_units = int(s.units.max()) + 1
    assert n_units >= 4
    sequence = list(range(n_units))
    counts = np.bincount(s.units, minlength=n_units)
    c = np.concatenate([[0.0], np.cumsum(counts[sequence]) / s.n])
    passing = [True] * (n_units + 1)
    passing[1] = passing[2] = False  # after the source, prefixes 1 and 2 fail, 3 passes
    threshold = s._thresholds(sequence, passing)
    # the mixture of prefix 3 is shown from where the run starts, not after the source
    assert np.allclose(threshold[np.isin(s.units, [0, 1, 2])], c[1])
    assert np.allclose(threshold[s.units == 3], c[4])
    s._threshold = threshold
    assert not s.selection(c[1] - 1e-6).any()
    assert np.array_equal(s.selection(c[1] + 1e-6), np.isin(s.units, [0, 1, 2]))
    # before the target, the last passing mixture is kept to the end of the run
    passing = [True] * (n_units + 1)
    passing[n_units - 1] = False
    threshold = s._thresholds(sequence, passing)
    assert np.allclose(threshold[s.units == n_units - 2], 1.0) and np.allclose(threshold[s.units == n_units - 1], 1.0)
    # between two mixtures, the nearer one
    passing = [True] * (n_units + 1)
    passing[2] = False
    threshold = s._thresholds(sequence, passing)
    assert np.allclose(threshold[s.units == 1], (c[1] + c[3]) / 2)


def test_kept_mesh_gaps_are_the_measured_ones(furniture, monkeypatch):
    # every blend and plan as with each gap measured afresh
    from vizcraft.blend import synthesis

    planned = {}
    for fresh in (False, True):
        if fresh:
            monkeypatch.setattr(synthesis.BlendSession, "mesh_gap",
                                lambda self, sel, T, a, b, linear=None: self._measure_gap(sel, T, a, b, linear))
        for a, b in (("chair_0", "table_0"), ("table_0", "chair_0"), ("chair_0", "chair_1")):
            s = BlendSession(furniture[a], furniture[b])
            blends = [s.blend(w) for w in (0.25, 0.5, 0.75)]
            planned[fresh, a, b] = (s.threshold.tolist(), [r.translations.tolist() for r in blends])
    for a, b in (("chair_0", "table_0"), ("table_0", "chair_0"), ("chair_0", "chair_1")):
        assert planned[False, a, b] == planned[True, a, b]
    s = BlendSession(furniture["chair_0"], furniture["table_0"])
    r = s.blend(0.5)
    first = s.mesh_gap(r.from_target, r.translations, 0, 1, r.linear)
    first[1][:] = 1e9  # what a caller does with the points it is given stays its own
    again = s.mesh_gap(r.from_target, r.translations, 0, 1, r.linear)
    assert again[0] == first[0] and np.all(again[1] < 1e9)
