"""Plausibility checks (issue #27) on the procedural shapes the demo blends."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.analysis import analyze_shape
from vizcraft.blend import BlendSession
from vizcraft.blend.operations import blend_chain
from vizcraft.blend.plausibility import (CHECKS, check_blend, check_complete, check_interpenetration,
                                         repeated_groups)
from vizcraft.blend.synthesis import BlendResult
from vizcraft.cli import app
from vizcraft.geometry import load_shape
from vizcraft.synthetic import make_shape, write_fixture

# the demo corpus (vizcraft.synthetic.generate_corpus) builds chair_00/chair_01/table_00
# from these same (category, seed) pairs
DEMO = (("chair", 0), ("chair", 1), ("table", 0))


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    root = tmp_path_factory.mktemp("plausibility")
    out = {}
    for cat, seed in DEMO:
        path = write_fixture(*make_shape(cat, seed), root / cat / f"{cat}_{seed}.glb")
        out[f"{cat}_{seed}"] = analyze_shape(load_shape(path))
    out["_root"] = root
    return out


def legacy(shapes, a, b):
    """A session with the synthesis the demo used when the issue was filed."""
    return BlendSession(shapes[a], shapes[b], plausible=False)


def test_chair_legs_through_the_tabletop_are_caught(shapes):
    s = legacy(shapes, "chair_0", "table_0")
    result = s.blend(0.5)
    check = check_interpenetration(s, result)
    assert not check.passed
    offenders = {(o["part"], o["inside"]) for o in check.detail["offenders"]}
    assert any(p.startswith("source/leg_") and q == "target/top" for p, q in offenders), offenders


def test_the_two_legged_chair_of_the_demo_sequence_is_caught(shapes):
    s = legacy(shapes, "chair_0", "chair_1")
    result = s.blend(0.6)
    legs = sum(p.name.split("/")[1].startswith("leg_") for p in result.shape.parts)
    assert legs == 2  # the failure the issue reports, reproduced
    verdict = check_blend(s, result)
    assert {"complete", "standing"} <= set(verdict.failed)
    partial = verdict.checks["complete"].detail["partial"]
    assert any(g["in_blend"] == 2 and g["in_input"] == 4 for g in partial)


def test_table_to_chair_with_the_seat_under_the_tabletop_is_caught(shapes):
    s = legacy(shapes, "table_0", "chair_0")
    verdict = check_blend(s, s.blend(0.5))
    assert not verdict.passed and "interpenetration" in verdict.failed
    assert verdict.warnings() and all("check" in line for line in verdict.warnings())


def test_a_search_verdict_stops_at_the_first_failure_and_agrees_with_the_full_one(shapes):
    order = ("complete", "standing", "interpenetration", "attached")
    for a, b, w in (("chair_0", "chair_1", 0.6), ("table_0", "chair_0", 0.5), ("chair_0", "table_0", 0.5)):
        s = legacy(shapes, a, b)
        result = s.blend(w)
        full = check_blend(s, result, order)
        quick = check_blend(s, result, order, first_failure=True)
        assert quick.passed == full.passed is False
        assert quick.failed == full.failed[:1]  # the first failing check, and nothing run after it
        assert list(quick.checks) == list(order[: order.index(full.failed[0]) + 1])
        if quick.failed == ["interpenetration"]:  # stopped at an offender, but a real one
            offenders = full.checks["interpenetration"].detail["offenders"]
            assert quick.checks["interpenetration"].detail["offenders"][0] in offenders


def test_the_plan_chooses_as_it_would_with_every_verdict_whole(shapes, monkeypatch):
    from vizcraft.blend import synthesis

    planned = {}
    for whole in (False, True):
        if whole:  # every candidate checked in full, every contact measured
            monkeypatch.setattr(synthesis, "check_blend", lambda s, r, c, first_failure=False: check_blend(s, r, c))
        for a, b in (("chair_0", "table_0"), ("table_0", "chair_0"), ("chair_0", "chair_1")):
            s = BlendSession(shapes[a], shapes[b])
            planned[whole, a, b] = (s.threshold.tolist(), s.plan["failing_prefixes"], s.plan["candidates_checked"])
    for a, b in (("chair_0", "table_0"), ("table_0", "chair_0"), ("chair_0", "chair_1")):
        assert planned[False, a, b] == planned[True, a, b]


def test_a_part_pushed_through_another_fails_interpenetration(shapes):
    s = BlendSession(shapes["chair_1"], shapes["chair_0"])
    base = s.blend(0.0)
    assert check_interpenetration(s, base).passed
    leg = next(j for j in range(s.n) if any(shapes["chair_1"].parts[i].name == "leg_front_left" for i in s.src_nodes[j]))
    t = base.translations.copy()
    t[leg, 1] += 0.1  # 10 cm up: through the seat
    pushed = BlendResult(s._assemble(base.from_target, base.rotations, t), base.from_target, base.rotations, t)
    check = check_interpenetration(s, pushed)
    assert not check.passed and check.value > 0.01
    assert "source/leg_front_left" in check.detail["worst_pair"]


def test_a_good_blend_passes_all_five(shapes):
    s = BlendSession(shapes["chair_1"], shapes["chair_0"])
    verdict = check_blend(s, s.blend(0.5))
    assert set(verdict.checks) == set(CHECKS)
    assert verdict.passed, verdict.to_dict()
    assert verdict.checks["attached"].value == 1 and verdict.checks["standing"].value <= 3.0
    assert verdict.checks["ends"].detail["unmatched"] == {"source": [], "target": []}


def test_planned_synthesis_passes_where_the_legacy_one_failed(shapes):
    # the demo's failures: chair->table at 0.5 and chair_00->chair_01 at 0.5 and 0.6
    for a, b, ws in (("chair_0", "table_0", (0.5,)), ("chair_0", "chair_1", (0.5, 0.6)), ("table_0", "chair_0", (0.5,))):
        s = BlendSession(shapes[a], shapes[b])
        for w in ws:
            result = s.blend(w)
            verdict = check_blend(s, result)
            assert verdict.passed, (a, b, w, verdict.to_dict())
        legs = [sum(p.name.split("/")[1].startswith("leg_") for p in s.blend(w).shape.parts) for w in np.linspace(0, 1, 21)]
        if a.startswith("chair") and b.startswith("chair"):
            assert set(legs) == {4}, legs  # never a leg count outside the inputs'
    assert s.plan["candidates_checked"] > 0


def test_planned_switching_stays_monotone_with_units_whole(shapes):
    s = BlendSession(shapes["chair_0"], shapes["chair_1"])
    previous = np.zeros(s.n, bool)
    for w in np.linspace(0, 1, 41):
        sel = s.selection(w)
        assert np.all(sel >= previous)
        assert all(len(set(sel[s.units == u])) == 1 for u in np.unique(s.units))
        previous = sel
    assert previous.all()


def test_every_step_of_a_planned_chain_passes(shapes):
    steps = blend_chain(shapes["chair_0"], [shapes["chair_1"], shapes["table_0"]], [0.5, 0.5])
    for st in steps:
        assert check_blend(st.session, st.result, ("attached", "complete", "interpenetration", "standing")).passed


def test_repeated_groups_join_congruent_symmetry_groups(shapes):
    # chair_1's mirror symmetry pairs its front legs and its back legs; all four are one group
    a = shapes["chair_1"]
    names = [sorted(a.parts[i].name for i in g) for g in repeated_groups(a)]
    assert ["leg_back_left", "leg_back_right", "leg_front_left", "leg_front_right"] in names


def test_complete_counts_present_members(shapes):
    s = BlendSession(shapes["chair_1"], shapes["chair_0"])
    assert check_complete(s, s.blend(0.0)).passed and check_complete(s, s.blend(1.0)).passed


def test_unknown_check_names_are_refused(shapes):
    s = BlendSession(shapes["chair_1"], shapes["chair_0"])
    with pytest.raises(ValueError, match="unknown plausibility checks"):
        check_blend(s, s.blend(0.5), checks=("attached", "upright"))


def test_cli_blend_json_reports_checks_and_warns(shapes, tmp_path):
    root = shapes["_root"]
    r = CliRunner().invoke(app, ["blend", str(root / "chair" / "chair_0.glb"), str(root / "table" / "table_0.glb"),
                                 "-w", "0.5", "--legacy-synthesis", "-o", str(tmp_path / "b.glb"), "--json"])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout)
    assert set(CHECKS) <= set(payload["checks"]) and payload["unmatched"] == {"source": [], "target": []}
    assert payload["checks"]["interpenetration"]["passed"] is False
    assert "warning" in r.stderr and "interpenetration check" in r.stderr


def test_crowd_keeps_only_plausible_variations_and_counts_the_rest(shapes):
    from vizcraft.blend.operations import crowd

    analyses = [shapes["chair_0"], shapes["chair_1"], shapes["table_0"]]
    kept = crowd(analyses, 6, seed=1)
    plain = crowd(analyses, 6, seed=1, plausible_only=False)
    assert kept.candidates >= len(kept) and kept.rejected["total"] == kept.candidates - len(kept)
    assert plain.rejected == {"total": 0}
    reasons = {k for k in kept.rejected if k != "total"}
    assert reasons <= {"attached", "complete", "interpenetration", "standing"}


def test_the_plan_reports_each_step(shapes):
    s = BlendSession(shapes["chair_0"], shapes["table_0"])
    calls = []
    with s.reporting_plan(lambda done, total: calls.append((done, total))):
        s.threshold
    assert s.plan_progress is None
    units = int(s.units.max()) + 1
    assert calls and calls[-1] == (units, units)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls) and {t for _, t in calls} == {units}
