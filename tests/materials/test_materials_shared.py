"""Material memex on a small subset of the real models in ../shared/data/models (skipped when absent)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.corpus import Corpus, analyze_paths
from vizcraft.geometry import load_shape
from vizcraft.materials.cli import app
from vizcraft.materials.evaluate import evaluate
from vizcraft.materials.memex import load_or_build_memex

from tests.helpers import SHARED_MODELS, requires_shared

pytestmark = [requires_shared(), pytest.mark.shared]

DATABASE = [
    "kenney_starter_kit_racing/vehicle-truck-green.glb",
    "kenney_starter_kit_racing/vehicle-truck-purple.glb",
    "kenney_starter_kit_racing/vehicle-motorcycle.glb",
    "kenney_furniture_fbx2glb/desk.glb",
    "kenney_furniture_fbx2glb/bathroomSink.glb",
    "kenney_furniture_fbx2glb/bedSingle.glb",
    "kenney_furniture_fbx2glb/kitchenFridge.glb",
]
QUERY = "kenney_starter_kit_racing/vehicle-truck-yellow.glb"


def test_real_subset_build_assign_and_eval(tmp_path):
    files = [SHARED_MODELS / f for f in DATABASE]
    analyze_paths(files, tmp_path / "corpus", workers=1)
    corpus = Corpus(tmp_path / "corpus")
    memex, rebuilt = load_or_build_memex(corpus)
    assert rebuilt and memex.n_objects == len(DATABASE) and memex.part_has_material.all()
    # specular-glossiness (Kenney furniture) and palette-textured materials are all in the 8-vectors
    assert np.isfinite(memex.part_vectors).all() and memex.part_vectors.std(0)[:3].max() > 0.05
    counts = memex.contact_counts([1e-4, 1e-3, 5e-3])
    assert counts["0.0001"] <= counts["0.001"] <= counts["0.005"] and counts["0.005"] > 0
    runner = CliRunner()
    out = tmp_path / "truck.glb"
    r = runner.invoke(app, ["assign", str(SHARED_MODELS / QUERY), "--corpus", str(corpus.root), "-o", str(out),
                            "--json"])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout)
    assert all(0.0 <= p["probability"] <= 1.0 for p in payload["assignment"])
    result = load_shape(out)
    assert len(result.parts) == len(payload["assignment"])
    assert all(np.isfinite(m.base_color).all() for m in result.materials)
    ev = evaluate(memex, limit=3)
    assert ev["objects"] == 3
    for name, m in ev["methods"].items():
        assert np.isfinite(m["error"]["mean"]) and 0.0 <= m["plausibility"]["mean"] <= 1.0
        if name != "mean_colour":   # the hedge has no ranking
            assert 0.0 <= m["top1"]["mean"] <= 1.0 and 0.0 <= m["class_top1"]["mean"] <= 1.0
    assert ev["bp_converged"] == 3
