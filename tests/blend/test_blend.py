"""Blend synthesis on procedural fixtures: the properties the spec judges."""

import numpy as np
import pytest

from vizcraft.analysis import analyze_shape
from vizcraft.blend import BlendSession, contact_gaps, match_shapes
from vizcraft.synthetic import make_shape, write_fixture
from vizcraft.geometry import load_shape


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    root = tmp_path_factory.mktemp("blend")
    out = {}
    for cat, seed in (("chair", 0), ("chair", 1), ("table", 0), ("table", 1), ("robot", 0), ("robot", 1)):
        scene, truth = make_shape(cat, seed)
        out[f"{cat}_{seed}"] = analyze_shape(load_shape(write_fixture(scene, truth, root / f"{cat}_{seed}.glb")))
    return out


def vertices(shape):
    return np.concatenate([p.vertices for p in shape.parts])


def test_matching_is_one_to_one_on_every_level(shapes):
    m = match_shapes(shapes["chair_0"], shapes["table_0"])
    for k in range(m.depth):
        src, tgt = m.source[k], m.target[k]
        assert len(src) == len(tgt)
        assert sorted(p for n in src for p in n) == list(range(len(shapes["chair_0"].parts)))
        assert sorted(p for n in tgt for p in n) == list(range(len(shapes["table_0"].parts)))
        assert all(len(n) > 0 for n in src) and all(len(n) > 0 for n in tgt)
        if k:
            for j, p in enumerate(m.parent[k]):  # nested in the parent's parts
                assert set(src[j]) <= set(m.source[k - 1][p]) and set(tgt[j]) <= set(m.target[k - 1][p])


def test_weights_zero_and_one_reproduce_source_and_target(shapes):
    src, tgt = shapes["chair_0"], shapes["chair_1"]
    s = BlendSession(src, tgt)
    at0 = s.blend(0.0).shape
    assert np.array_equal(np.sort(vertices(at0), axis=0), np.sort(np.concatenate([p.vertices for p in src.parts]), axis=0))
    at1 = s.blend(1.0).shape
    expected = s.to_blend(np.concatenate([p.vertices for p in tgt.parts]))
    assert np.allclose(np.sort(vertices(at1), axis=0), np.sort(expected, axis=0))
    assert len(at1.parts) == len(tgt.parts)


def test_switching_is_monotone_and_symmetric_nodes_switch_together(shapes):
    s = BlendSession(shapes["chair_0"], shapes["table_0"])
    previous = np.zeros(s.n, bool)
    for w in np.linspace(0, 1, 41):
        sel = s.selection(w)
        assert np.all(sel >= previous)  # never switches back
        for u in np.unique(s.units):
            assert len(set(sel[s.units == u])) == 1  # a unit switches as one
        previous = sel
    assert previous.all()
    # the chair's four legs are one unit (mirror + front/back symmetry)
    names = [[shapes["chair_0"].parts[i].name for i in n] for n in s.src_nodes]
    legs = [j for j, n in enumerate(names) if any(x.startswith("leg_") for x in n)]
    assert len(legs) >= 2 and len(set(s.units[legs])) == 1


def test_blends_are_deterministic_and_contacts_close(shapes):
    s = BlendSession(shapes["chair_0"], shapes["chair_1"])
    a, b = s.blend(0.5), BlendSession(shapes["chair_0"], shapes["chair_1"]).blend(0.5)
    assert np.array_equal(vertices(a.shape), vertices(b.shape))
    assert 0 < a.from_target.sum() < s.n
    gaps = contact_gaps(s, a)
    assert len(gaps) > 0
    # most contacts of the blend hold within 0.5 % of the diagonal (conflicting cycles may not)
    assert np.mean(gaps <= 0.005 * s.source.diagonal) >= 0.75


@pytest.mark.parametrize("pair", [("table_0", "table_1"), ("robot_0", "robot_1"), ("chair_0", "table_0")])
def test_every_mutual_contact_closes_mesh_to_mesh(shapes, pair):
    s = BlendSession(shapes[pair[0]], shapes[pair[1]])
    for w in np.linspace(0.1, 0.9, 9):
        result = s.blend(w)
        gaps = contact_gaps(s, result)
        assert len(gaps) and gaps.max() <= 0.005 * s.source.diagonal, (w, gaps.max() / s.source.diagonal)


def test_mirror_symmetric_inputs_give_a_mirror_symmetric_blend(shapes):
    s = BlendSession(shapes["chair_0"], shapes["chair_1"])
    for w in (0.3, 0.5, 0.7):
        v = vertices(s.blend(w).shape)
        mirrored = v * np.array([-1.0, 1.0, 1.0])
        from scipy.spatial import cKDTree

        d, _ = cKDTree(v).query(mirrored)
        # symmetric up to the sampling noise of the mean contact points (under half a
        # sample spacing; the spec's contact tolerance is 0.5 % of the diagonal)
        assert d.max() < 5e-3 * s.source.diagonal


def test_brush_changes_only_the_chosen_nodes(shapes):
    s = BlendSession(shapes["robot_0"], shapes["chair_0"])
    base = s.blend(0.0)
    chosen = [0]
    r = s.brush(chosen)
    assert r.from_target.tolist() == [j in chosen for j in range(s.n)]
    names = {p.name for p in r.shape.parts}
    assert all(("target/" in n) == any(n == f"target/{s.target.parts[i].name}" for i in s.tgt_nodes[0]) for n in names)
    with pytest.raises(ValueError, match="does not exist"):
        s.brush([s.n + 5])
    assert len(base.shape.parts) == len(s.source.parts)


def test_chain_of_three_contains_parts_of_all_three(shapes):
    from vizcraft.blend.operations import blend_chain

    # the plain switch order: with the plausibility plan (the default) the second step holds
    # back to prefixes that pass the checks, which here replace all of chair_1's parts
    # (tests/blend/test_plausibility.py checks the planned chain)
    steps = blend_chain(shapes["chair_0"], [shapes["chair_1"], shapes["table_0"]], [0.5, 0.5], plausible=False)
    final = steps[-1].result.shape
    origins = {p.name.split("/")[0] for p in final.parts}
    # names nest: "source/source/seat" came from chair_0, "source/target/..." from chair_1, "target/..." from table_0
    from_first = [p for p in final.parts if p.name.startswith("source/source/")]
    from_second = [p for p in final.parts if p.name.startswith("source/target/")]
    from_third = [p for p in final.parts if p.name.startswith("target/")]
    assert from_first and from_second and from_third, origins


def test_cli_blend_brush_matrix_and_crowd(shapes, tmp_path):
    import json

    from typer.testing import CliRunner

    from vizcraft.cli import app
    from vizcraft.corpus import analyze_paths
    from vizcraft.synthetic import make_shape, write_fixture

    models = tmp_path / "models"
    for cat, seed in (("chair", 0), ("chair", 1), ("table", 0)):
        write_fixture(*make_shape(cat, seed), models / cat / f"{cat}_{seed}.glb")
    corpus = tmp_path / "corpus"
    analyze_paths([models], corpus, workers=1)
    run = CliRunner().invoke
    r = run(app, ["blend", "chair/chair_0", "chair/chair_1", "--corpus", str(corpus), "--list-nodes", "--json"])
    assert r.exit_code == 0, r.output
    nodes = json.loads(r.stdout)["nodes"]
    assert nodes and all(n["source_parts"] and n["target_parts"] for n in nodes)
    out = tmp_path / "half.glb"
    r = run(app, ["blend", "chair/chair_0", "chair/chair_1", "table/table_0", "--weights", "0.5,0.4", "--corpus",
                  str(corpus), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout)
    assert len(payload["steps"]) == 2 and out.is_file()
    # the first pair's matching is cached in the corpus and reused by the next run
    cached = list((corpus / "matches").glob("*.json"))
    assert cached
    from vizcraft.blend.operations import _SESSIONS

    _SESSIONS.clear()
    again = json.loads(run(app, ["blend", "chair/chair_0", "chair/chair_1", "table/table_0", "--weights", "0.5,0.4",
                                 "--corpus", str(corpus), "-o", str(tmp_path / "again.glb"), "--json"]).stdout)
    assert again["steps"][0]["matching_s"] == 0.0
    assert again["steps"][0]["nodes_from_target"] == payload["steps"][0]["nodes_from_target"]
    (cached[0]).write_text("{not json")  # a damaged entry is recomputed, not fatal
    _SESSIONS.clear()
    assert run(app, ["blend", "chair/chair_0", "chair/chair_1", "--corpus", str(corpus), "-o",
                     str(tmp_path / "third.glb")]).exit_code == 0
    assert len(load_shape(out).parts) == payload["parts"]
    for suffix in (".obj", ".ply"):
        assert run(app, ["blend", "chair/chair_0", "chair/chair_1", "--corpus", str(corpus), "-o",
                         str(tmp_path / f"b{suffix}")]).exit_code == 0
    r = run(app, ["brush", "chair/chair_0", "table/table_0", "--nodes", "0", "--corpus", str(corpus),
                  "-o", str(tmp_path / "brush.glb"), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["nodes_from_target"] == 1
    bad = run(app, ["brush", "chair/chair_0", "table/table_0", "--nodes", "99", "--corpus", str(corpus),
                    "-o", str(tmp_path / "x.glb")])
    assert bad.exit_code == 2 and "does not exist" in bad.output
    r = run(app, ["blend-matrix", "chair/chair_0", "chair/chair_1", "table/table_0", "--corpus", str(corpus),
                  "-o", str(tmp_path / "m.png"), "--cell", "96"])
    assert r.exit_code == 0 and (tmp_path / "m.png").is_file()
    r = run(app, ["crowd", "chair/chair_0", "chair/chair_1", "table/table_0", "-n", "4", "--corpus", str(corpus),
                  "-o", str(tmp_path / "crowd"), "--json"])
    assert r.exit_code == 0, r.output
    variations = json.loads(r.stdout)["variations"]
    assert 1 <= len(variations) <= 4 and (tmp_path / "crowd" / "crowd.png").is_file()
    assert len({(v["source"], v["target"], v["nodes_from_target"], v["weight"]) for v in variations}) == len(variations)
    # a source alone blends with a built-in library model (tests/library covers the result)
    r = run(app, ["blend", "chair/chair_0", "--corpus", str(corpus), "-o", str(tmp_path / "alone.glb")])
    assert r.exit_code == 0 and "built-in blend library" in r.output, r.output
    assert run(app, ["blend", "chair/chair_0", "chair/chair_1", "--corpus", str(corpus), "-o", str(tmp_path / "x.fbx")]).exit_code == 2
