"""The analysis recovers the known answers of every procedural fixture category."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from vizcraft.analysis import analyze_shape
from vizcraft.synthetic import CATEGORIES, make_shape, write_fixture
from vizcraft.geometry import load_shape

CASES = [(c, s, e) for c in CATEGORIES for s in (0, 1) for e in (False, True)]


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    root = tmp_path_factory.mktemp("fixtures")
    out = {}
    for category, seed, exploded in CASES:
        scene, truth = make_shape(category, seed, exploded=exploded)
        path = write_fixture(scene, truth, root / f"{truth.name}.glb")
        out[(category, seed, exploded)] = (truth, analyze_shape(load_shape(path)))
    return out


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}{'-exploded' if c[2] else ''}")
def test_parts_contacts_and_symmetry_match_the_truth(analysed, case):
    truth, a = analysed[case]
    names = [p.name for p in a.parts]
    assert sorted(names) == sorted(truth.part_names)
    got = {tuple(sorted((names[i], names[j]))) for i, j in a.contact_pairs()}
    assert got == {tuple(sorted(c)) for c in truth.contacts}
    sym = a.symmetry
    assert sym.kind == truth.symmetry["type"]
    if sym.kind == "reflection":
        n = np.asarray(truth.symmetry["normal"], float)
        angle = np.degrees(np.arccos(min(1.0, abs(float(sym.normal @ n)))))
        assert angle < 1.0
        offset = abs(float((sym.point - np.asarray(truth.symmetry["point"], float)) @ n))
        assert offset < 0.002 * a.diagonal
    elif sym.kind == "translation":
        # the step, or a multiple of it where that has more support (argmax, as in the thesis)
        t = np.asarray(truth.symmetry["offset"], float)
        k = round(float(abs(sym.offset @ t) / (t @ t)))
        assert 1 <= k <= 3
        assert min(np.linalg.norm(sym.offset - k * t), np.linalg.norm(sym.offset + k * t)) < 0.01 * k * np.linalg.norm(t)
        assert sym.support >= truth.symmetry["support"] - 1e-6
    elif sym.kind == "rotation":
        axis = np.asarray(truth.symmetry["axis"], float)
        assert abs(abs(float(sym.axis @ axis)) - 1) < 1e-3
        assert np.degrees(sym.angle) == pytest.approx(truth.symmetry["angle_deg"], abs=0.5)


@pytest.mark.parametrize("case", [c for c in CASES if not c[2]], ids=lambda c: f"{c[0]}-{c[1]}")
def test_hierarchy_is_nested_connected_and_reaches_single_parts(analysed, case):
    truth, a = analysed[case]
    h = a.hierarchy
    n = len(a.parts)
    if n == 1:
        assert h.depth == 1
        return
    assert h.depth >= 2
    edges = a.adjacency
    for level in range(h.depth):
        covered = sorted(p for node in h.level(level) for p in node.parts)
        assert covered == list(range(n))  # each level partitions the parts
    for node in h.nodes:
        if node.parent >= 0:
            assert set(node.parts) <= set(h.nodes[node.parent].parts)
        if node.level > 0 and len(node.parts) > 1:
            idx = {p: k for k, p in enumerate(node.parts)}
            e = np.array([(idx[i], idx[j]) for i, j in edges if i in idx and j in idx]).reshape(-1, 2)
            g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(idx), len(idx)))
            assert connected_components(g, directed=False)[0] == 1
    assert a.adjacency_is_contact.all()  # no floating parts in an assembled fixture
    assert all(len(node.parts) == 1 for node in h.level(h.depth - 1))
    # about log2(parts) levels, as in the thesis (merging may add a few)
    # at most about 2 log2(parts) levels; fewer where many equal parts stay apart (95 % ties)
    assert 1 <= h.depth - 1 <= 2 * np.log2(n) + 2


def test_mirror_partners_switch_together(analysed):
    truth, a = analysed[("chair", 0, False)]
    finest = a.hierarchy.level(a.hierarchy.depth - 1)
    by_name = {a.parts[n.parts[0]].name: n for n in finest}
    pairs = [(k, k.replace("left", "right")) for k in by_name if "left" in k and k.replace("left", "right") in by_name]
    assert pairs
    for left, right in pairs:
        assert by_name[left].partner == by_name[right].id
        assert by_name[left].group == by_name[right].group
