"""The built-in libraries (poses, material memex, blend models): what is shipped matches its
manifest and its sources, and every command that falls back on them gives real results with
no shared data at all."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.helpers import SHARED_DATA, simple_chair
from vizcraft.analysis import AnalysisSettings
from vizcraft.analysis.pipeline import ShapeAnalysis
from vizcraft.cli import app
from vizcraft.corpus.library import (
    library_analysis,
    library_index,
    library_shape_bytes,
    library_shape_names,
    load_library_shape,
)
from vizcraft.corpus.store import file_hash
from vizcraft.geometry import load_shape, write_shape
from vizcraft.library import LIBRARY_DIR, MANIFEST_FILE, POSES_FILE, content_digest, read_manifest
from vizcraft.npzfile import read_npz

requires_shared_data = pytest.mark.skipif(not (SHARED_DATA / "models").is_dir(),
                                          reason=f"shared data not found at {SHARED_DATA}")


@pytest.fixture
def no_shared(monkeypatch, tmp_path):
    """The commands' default data paths pointed at a folder that does not exist."""
    monkeypatch.setenv("VIZCRAFT_SHARED_DATA", str(tmp_path / "no-shared-data"))
    monkeypatch.delenv("VIZCRAFT_MOCAP", raising=False)
    return tmp_path


@pytest.fixture(scope="module")
def chair_file(tmp_path_factory):
    """A user's model of boxes: 6 parts, materials m0 and m1 (no library material is named so)."""
    path = tmp_path_factory.mktemp("chair") / "chair.glb"
    write_shape(simple_chair(), path)
    return path


@pytest.fixture(scope="module")
def dining_chair(tmp_path_factory):
    """A user's dining chair (seat, legs, back posts, slats), procedural."""
    from vizcraft.synthetic.procedural import make_chair

    path = tmp_path_factory.mktemp("dining") / "dining_chair.glb"
    make_chair(0)[0].export(path)
    return path


LIBRARY_SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "build_libraries.py"


def _json(result) -> dict:
    return json.loads(result.stdout[result.stdout.index("{"):])


# ---------------------------------------------------------------------------- what is shipped
def test_the_shipped_files_match_the_manifest():
    manifest = read_manifest()
    shipped = sorted(p.relative_to(LIBRARY_DIR).as_posix() for p in LIBRARY_DIR.rglob("*") if p.is_file())
    assert shipped == sorted([*manifest["outputs"], MANIFEST_FILE])
    for name, digest in manifest["outputs"].items():
        assert content_digest(LIBRARY_DIR / name) == digest, f"{name} differs from the manifest: rebuild"
    size = sum((LIBRARY_DIR / n).stat().st_size for n in shipped)
    assert size <= 20e6, f"the libraries take {size / 1e6:.1f} MB"
    # only sources whose licence allows redistribution, each attributed
    assert all(k.startswith(("mocap/cmu_", "models/kenney_", "models/quaternius_")) for k in manifest["inputs"])
    attribution = (LIBRARY_DIR / "ATTRIBUTION.md").read_text()
    assert all(w in attribution for w in ("CMU", "Kenney", "Quaternius", "CC0"))


@requires_shared_data
@pytest.mark.shared
def test_the_manifest_inputs_are_the_shared_files():
    for name, digest in read_manifest()["inputs"].items():
        assert file_hash(SHARED_DATA / name) == digest, f"{name} changed since the libraries were built"


@requires_shared_data
@pytest.mark.shared
def test_a_blend_model_rebuilds_to_the_shipped_digest(tmp_path):
    """The smallest blend model analysed afresh from its shared file, as the build script
    does, gives the shipped file's content (analysis and compaction are reproducible)."""
    from vizcraft.corpus.build import analyze_file

    index = library_index()
    name = min(index, key=lambda n: (index[n]["parts"], n))
    entry = index[name]
    source = next(SHARED_DATA.joinpath("models").glob(entry["source"] + ".*"))
    done = analyze_file(str(source), entry["source"], AnalysisSettings().to_dict())
    a = library_analysis(ShapeAnalysis.from_bytes(done["data"]), source, entry["category"])
    path = tmp_path / "x.npz"
    path.write_bytes(library_shape_bytes(a))
    assert content_digest(path) == read_manifest()["outputs"][f"blend/{entry['file']}"]


# ---------------------------------------------------------------------------- augment
def test_augment_uses_the_built_in_pose_library(no_shared):
    from vizcraft.augment.pose_database import PoseDatabase
    from vizcraft.synthetic.humans import write_annotated_set

    builtin = PoseDatabase.builtin()
    assert len(builtin) > 100 and all(s.startswith("cmu_via_") for s in builtin.sources)
    gait = PoseDatabase.procedural()
    assert np.linalg.norm(builtin.rotvecs[:, None] - gait.rotvecs[None], axis=-1).mean(-1).min() > 0.01
    write_annotated_set(no_shared / "set", count=1, width=256, height=320, seed=1)
    out = no_shared / "out"
    r = CliRunner().invoke(app, ["augment", str(no_shared / "set" / "images"), "--annotations",
                                 str(no_shared / "set" / "annotations.json"), "-n", "3", "-o", str(out),
                                 "--pose-radius", "150", "--json"])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "built-in pose library" in ln]
    assert len(lines) == 1 and f"{len(builtin)} poses from CMU mocap" in lines[0] and "--mocap" in lines[0]
    records = json.loads((out / "samples.json").read_text())["records"]
    sources = [rec["pose_source"] for rec in records if rec["pose_source"]]
    assert sources and all(s in builtin.sources for s in sources)     # real captured poses


# ---------------------------------------------------------------------------- materials
def test_materials_assign_and_suggest_use_the_built_in_memex(no_shared, chair_file):
    from vizcraft.materials.memex import builtin_memex

    memex = builtin_memex()
    names = {m.name for m in memex.materials}
    out = no_shared / "assigned.glb"
    r = CliRunner().invoke(app, ["materials", "assign", str(chair_file), "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    assert sum("built-in material library" in ln for ln in r.stderr.splitlines()) == 1
    payload = _json(r)
    assert payload["corpus"] == "built-in" and len(payload["assignment"]) == 6
    assert all(p["material"] in names for p in payload["assignment"])
    written = load_shape(out)
    assert {m.name for m in written.materials} <= names and {"m0", "m1"}.isdisjoint(m.name for m in written.materials)
    r = CliRunner().invoke(app, ["materials", "suggest", str(chair_file), "--part", "seat", "--top", "5", "--json"])
    assert r.exit_code == 0, r.output
    suggestions = _json(r)["suggestions"]
    assert len(suggestions) == 5 and all(s["name"] in names for s in suggestions)
    # the model's choice first, the alternatives after it (the similar objects' materials early)
    probabilities = [s["probability"] for s in suggestions]
    assert probabilities[0] == max(probabilities) and probabilities[0] > min(probabilities)
    assert len({s["candidate"] for s in suggestions}) == 5


# ---------------------------------------------------------------------------- blend, crowd
def test_blend_and_crowd_with_one_shape_take_a_library_partner(no_shared, dining_chair, chair_file):
    names = library_shape_names()
    assert "library:chair_00" in names and len({library_index()[n[8:]]["category"] for n in names}) >= 8
    out = no_shared / "blend.glb"
    r = CliRunner().invoke(app, ["blend", str(dining_chair), "-w", "0.6", "-o", str(out), "--json"])
    assert r.exit_code == 0, r.output
    notes = [ln for ln in r.stderr.splitlines() if "built-in blend library" in ln]
    assert len(notes) == 1
    payload = _json(r)
    partner = payload["targets"][0]
    assert partner in names and partner in notes[0]
    assert library_index()[partner[8:]]["category"] in ("chair", "stool")    # a chair's proportions
    step = payload["steps"][0]
    assert 0 < step["nodes_from_target"] < step["nodes"]
    # parts from both models
    blended = {p.name for p in load_shape(out).parts}
    own = {p.name for p in load_shape(dining_chair).parts}
    theirs = {p.name for p in load_library_shape(partner).parts}
    from_source = {n.split("/", 1)[1] for n in blended if n.startswith("source/")}
    from_target = {n.split("/", 1)[1] for n in blended if n.startswith("target/")}
    assert from_source and from_source <= own and from_target and from_target <= theirs, sorted(blended)
    # a library model by name, as the target; an unknown name lists the known ones
    r = CliRunner().invoke(app, ["blend", str(chair_file), "library:stool_00", "-o", str(no_shared / "b2.glb"), "--json"])
    assert r.exit_code == 0 and _json(r)["targets"] == ["library:stool_00"], r.output
    r = CliRunner().invoke(app, ["blend", str(chair_file), "library:nothing_07", "-o", str(no_shared / "b3.glb")])
    assert r.exit_code == 1 and "library:nothing_07" in r.output and "library:chair_00" in r.output
    # `corpus list` with no corpus lists the library (what the Blender add-on's panel offers)
    r = CliRunner().invoke(app, ["corpus", "list", "--json"])
    assert r.exit_code == 0, r.output
    assert [row["name"] for row in _json(r)["shapes"]] == names and _json(r)["corpus"] is None
    assert len([ln for ln in r.stderr.splitlines() if "built-in blend library" in ln]) == 1
    crowd = no_shared / "crowd"
    r = CliRunner().invoke(app, ["crowd", str(dining_chair), "-n", "3", "-o", str(crowd), "--json"])
    assert r.exit_code == 0, r.output
    payload = _json(r)
    assert payload["shapes"][1] == partner and len(payload["variations"]) >= 2
    assert any(0 < v["weight"] < 1 for v in payload["variations"])
    assert sum("built-in blend library" in ln for ln in r.stderr.splitlines()) == 1


def test_an_unknown_library_name_is_named_with_the_known_ones(tmp_path):
    res = CliRunner().invoke(app, ["blend", "library:nosuch", "library:chair_00", "-o", str(tmp_path / "x.glb")])
    assert res.exit_code != 0 and not (tmp_path / "x.glb").exists()
    message = " ".join(res.output.split())
    assert "library:nosuch: no such built-in library model (known: library:" in message
    assert "'library:nosuch" not in message          # the message, not a KeyError's repr


@requires_shared_data
@pytest.mark.shared
def test_the_pose_library_rebuilds_to_the_shipped_file(tmp_path):
    """scripts/build_libraries.py's pose step run afresh on the shared motion capture gives the
    shipped poses: the same clips and frames, the same rotations to 1e-9 rad (so a change to
    retargeting or deduplication is caught). Not byte for byte: the inverse kinematics'
    last bits differ between CPUs."""
    spec = importlib.util.spec_from_file_location("build_libraries", LIBRARY_SCRIPT)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    _, counts = script.build_poses(SHARED_DATA, tmp_path)
    built = read_npz((tmp_path / POSES_FILE).read_bytes(), "pose-database")
    shipped = read_npz((LIBRARY_DIR / POSES_FILE).read_bytes(), "pose-database")
    assert counts["poses"] > 0 and built.meta == shipped.meta
    assert set(built.arrays) == set(shipped.arrays)
    for name, a in shipped.arrays.items():
        b = built.arrays[name]
        assert b.shape == a.shape and b.dtype == a.dtype, name
        if a.dtype.kind == "f":
            assert np.allclose(b, a, rtol=0, atol=1e-9), (name, float(np.abs(b - a).max()))
        else:
            assert np.array_equal(b, a), name
