"""What `crowd` says about the candidates it rejected (issue #27)."""

import json

import pytest
import trimesh
from typer.testing import CliRunner

from vizcraft.analysis import analyze_shape
from vizcraft.blend.operations import crowd
from vizcraft.blend.synthesis import PLAN_CHECKS
from vizcraft.cli import app
from vizcraft.geometry import load_shape
from vizcraft.synthetic import make_shape, write_fixture


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("crowd_report")
    return [write_fixture(*make_shape(cat, seed), root / f"{cat}_{seed}.glb")
            for cat, seed in (("chair", 0), ("chair", 1), ("table", 0))]


def test_crowd_counts_what_the_plans_rejected(files):
    analyses = [analyze_shape(load_shape(f)) for f in files]
    kept = crowd(analyses, 4, seed=2)
    planned = kept.plan_rejected
    assert 1 <= planned["pairs"] <= 6 and planned["candidates"] >= planned["total"] > 0
    assert set(planned) - {"pairs", "candidates", "total"} <= set(PLAN_CHECKS) | {"contact_gap"}


def test_cli_crowd_reports_the_plans_rejections(files, tmp_path):
    r = CliRunner().invoke(app, ["crowd", *map(str, files), "-n", "3", "-o", str(tmp_path / "crowd"), "--json"])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout)
    assert payload["plan_rejected"]["total"] > 0 and "rejected" in payload
    assert "candidate blends that fail the plausibility checks" in r.stderr


def test_cli_crowd_of_shapes_that_cannot_mix_says_so(tmp_path):
    paths = []
    for k, size in enumerate(((1.0, 1.0, 1.0), (1.0, 2.0, 1.0))):  # one part each: nothing to mix
        paths.append(tmp_path / f"box_{k}.glb")
        trimesh.creation.box(extents=size).export(paths[-1])
    r = CliRunner().invoke(app, ["crowd", *map(str, paths), "-n", "2", "-o", str(tmp_path / "crowd")])
    assert r.exit_code == 1
    assert "no plausible variation" in r.output and "box_0.glb" in r.output
    assert not (tmp_path / "crowd" / "crowd.png").exists()
