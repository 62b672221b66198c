"""Every GLB the project writes passes the Khronos glTF validator with no error: bodies from
`vizcraft body export` (rest, posed, animated; every influence and four) and `vizcraft body edit`,
blends from `vizcraft blend`, material assignments from `vizcraft materials assign`, and
the procedural fixtures of `vizcraft fixtures`. Skips, saying why, without node or the
validator (``tests.helpers.gltf_validator``)."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest
from typer.testing import CliRunner

from vizcraft.body.edit import Body
from vizcraft.body.model import POSE_JOINTS
from vizcraft.body.shape_space import shape_space
from vizcraft.cli import app
from vizcraft.geometry import load_shape, write_shape
from vizcraft.reshape.track_file import Track

from tests.helpers import SHARED_MODELS, requires_shared
from tests.helpers.gltf_validator import errors_of, validate_files, validate_glb, validator_or_skip

runner = CliRunner()


def _run(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def _assert_valid(paths):
    reports = validate_files(paths)
    bad = {str(p): errors_of(r) for p, r in reports.items() if errors_of(r)}
    assert not bad, json.dumps(bad, indent=1)
    assert all(r["issues"]["numErrors"] == 0 for r in reports.values())


def test_the_validator_sees_an_error():
    """A GLB with a broken accessor (count past its buffer) is reported, so a clean report means something."""
    validator_or_skip()
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"), buffers=[pygltflib.Buffer(byteLength=12)],
                           bufferViews=[pygltflib.BufferView(buffer=0, byteLength=12)],
                           accessors=[pygltflib.Accessor(bufferView=0, componentType=pygltflib.FLOAT, count=9,
                                                         type=pygltflib.VEC3)],
                           meshes=[pygltflib.Mesh(primitives=[pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=0))])])
    gltf.set_binary_blob(b"\0" * 12)
    assert errors_of(validate_glb(b"".join(gltf.save_to_bytes())))


def test_every_glb_writer_passes_the_validator(tmp_path):
    validator_or_skip()
    written = []
    # bodies: the default at rest (every influence), posed from a body file with four, animated from a track
    _run("body", "export", "-o", tmp_path / "rest.glb")
    sp = shape_space()
    rng = np.random.default_rng(1)
    body = Body.from_pca(rng.normal(0, 1, sp.n_components) * sp.stdev)
    body.save(tmp_path / "body.json", rng.normal(0, 0.3, (len(POSE_JOINTS), 3)), [0.1, 0.0, 0.2])
    _run("body", "export", "--from", tmp_path / "body.json", "--four-influences", "-o", tmp_path / "posed.glb")
    n = 5
    Track("clip.mp4", {"width": 320, "height": 240, "fps": 25.0}, np.arange(n), np.ones(n, bool), body.pca(),
          rng.normal(0, 0.3, (n, len(POSE_JOINTS), 3)), np.linspace(150, 170, n), rng.normal(160, 10, (n, 2)),
          np.full(n, 200.0), [b""] * n, {}, n).save(tmp_path / "clip.npz")
    _run("body", "export", "--track", tmp_path / "clip.npz", "-o", tmp_path / "clip.glb")
    _run("body", "edit", "-o", tmp_path / "edited.glb")
    written += [tmp_path / f for f in ("rest.glb", "posed.glb", "clip.glb", "edited.glb")]
    # procedural fixtures, a blend and a material assignment over them
    _run("fixtures", tmp_path / "models", "--per-category", "1")
    fixtures = sorted((tmp_path / "models").rglob("*.glb"))
    written += fixtures
    chair, table = (next(p for p in fixtures if p.parent.name == c) for c in ("chair", "table"))
    corpus = tmp_path / "corpus"
    (tmp_path / "pair" / "chair").mkdir(parents=True)
    (tmp_path / "pair" / "table").mkdir()
    (tmp_path / "pair" / "chair" / "a.glb").write_bytes(chair.read_bytes())
    (tmp_path / "pair" / "table" / "b.glb").write_bytes(table.read_bytes())
    _run("analyze", tmp_path / "pair", "--corpus", corpus, "--workers", "1")
    _run("blend", "chair/a", "table/b", "--corpus", corpus, "-o", tmp_path / "blend.glb")
    _run("materials", "assign", chair, "--corpus", corpus, "--workers", "1", "-o", tmp_path / "assigned.glb")
    written += [tmp_path / "blend.glb", tmp_path / "assigned.glb"]
    _assert_valid(written)


@pytest.mark.shared
@requires_shared()
def test_real_models_rewritten_pass_the_validator(tmp_path):
    """The shape writer (blends, assignments) on a spread of the real models' materials."""
    validator_or_skip()
    models = sorted(SHARED_MODELS.rglob("*.glb"))[::25]
    out = [write_shape(load_shape(m), tmp_path / f"{k:02d}.glb") for k, m in enumerate(models)]
    _assert_valid(out)
