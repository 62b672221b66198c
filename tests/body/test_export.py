"""`vizcraft body export`: the GLB skins back to the project's own posed bodies.

The files are read with pygltflib and trimesh and re-posed by ``tests.helpers.gltf_skin``
(linear blend skinning from the file's nodes, inverse bind matrices and weights), never
through the exporter's own arithmetic."""

from __future__ import annotations

import importlib.util
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from vizcraft.body.edit import Body, pose_body
from vizcraft.body.export import export_body
from vizcraft.body.measure import measure_mesh
from vizcraft.body.model import POSE_JOINTS
from vizcraft.body.shape_space import shape_space
from vizcraft.cli import app
from vizcraft.reshape.track_file import Track

from tests.helpers.gltf_skin import accessor, animation_times, load_glb, node_worlds, skinned_vertices

runner = CliRunner()
MM = 1e-3

# a strong pose: arms raised and crossed, a knee bent, the trunk turned (radians, Y-up axes)
POSE = np.zeros((len(POSE_JOINTS), 3))
POSE[POSE_JOINTS.index("upperarm01.L")] = [0.2, 0.0, 1.1]
POSE[POSE_JOINTS.index("upperarm01.R")] = [0.6, 0.3, -0.5]
POSE[POSE_JOINTS.index("lowerarm01.L")] = [0.0, 1.2, 0.0]
POSE[POSE_JOINTS.index("lowerleg01.R")] = [1.1, 0.0, 0.0]
POSE[POSE_JOINTS.index("upperleg01.L")] = [-0.7, 0.2, 0.1]
POSE[POSE_JOINTS.index("spine03")] = [0.1, 0.5, 0.0]
POSE[POSE_JOINTS.index("root")] = [0.0, 0.8, 0.15]


@pytest.fixture(scope="module")
def body():
    sp = shape_space()
    return Body.from_pca(np.random.default_rng(3).normal(0, 1, sp.n_components) * sp.stdev)


def test_a_posed_export_skins_back_to_the_projects_body(body):
    translation = np.array([0.3, -0.1, 0.25])
    expected, _ = pose_body(body, POSE, translation)
    glb = export_body(body, POSE, translation, max_influences=None)
    gltf = load_glb(glb)
    got = skinned_vertices(gltf)
    err = np.linalg.norm(got - expected, axis=1)
    assert err.max() < 1 * MM, f"every influence kept: {err.max() / MM:.3f} mm at worst"
    # the bind pose is the rest mesh, feet on the ground; trimesh reads the same mesh
    rest, faces = body.rest_mesh()
    scene = trimesh.load(io.BytesIO(glb), file_type="glb")
    mesh = next(iter(scene.geometry.values()))
    np.testing.assert_allclose(mesh.vertices, rest, atol=1e-5)
    np.testing.assert_array_equal(mesh.faces, faces)
    normals = accessor(gltf, gltf.meshes[0].primitives[0].attributes.NORMAL).astype(float)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert len(gltf.nodes) == 105 and gltf.nodes[0].name == "root" and len(gltf.skins[0].joints) == 104

    # the default keeps the 4 largest influences, renormalised: the same joints, only the
    # weights of the vertices with more influences differ
    four = load_glb(export_body(body, POSE, translation))
    attrs = four.meshes[0].primitives[0].attributes
    assert getattr(attrs, "JOINTS_1", None) is None
    w = accessor(four, attrs.WEIGHTS_0).astype(float)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(node_worlds(four), node_worlds(gltf))
    err4 = np.linalg.norm(skinned_vertices(four) - expected, axis=1)
    untouched = (accessor(gltf, gltf.meshes[0].primitives[0].attributes.WEIGHTS_1) == 0).all(1)
    assert err4[untouched].max() < 1 * MM
    print(f"4 influences in this pose: {err4.mean() / MM:.2f} mm mean, {np.percentile(err4, 99) / MM:.2f} mm "
          f"99th percentile, {err4.max() / MM:.1f} mm at worst ({(~untouched).sum()} vertices have more)")
    assert np.percentile(err4, 99) < 5 * MM


def _track(tmp_path, lam):
    """A four-frame track, frame 2 without a fit; the root moves 0.1 m right in frame 1 and
    0.2 m up in frame 3 (200 px a metre, the image's y down)."""
    rng = np.random.default_rng(7)
    rotvecs = rng.normal(0, 0.25, (4, len(POSE_JOINTS), 3))
    centre = np.array([320.0, 240.0])
    offset = centre + np.array([[0, 0], [20, 0], [5, 5], [0, -40]], float)
    track = Track("clip.mp4", {"width": 640, "height": 480, "fps": 30.0}, np.arange(10, 14),
                  np.array([True, True, False, True]), lam, rotvecs, np.full(4, 200.0), offset,
                  np.full(4, 350.0), [b""] * 4, {12: "frame 12: no person found"}, 4)
    path = tmp_path / "clip.track.npz"
    track.save(path)
    return path, rotvecs, np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0]], float)


def test_a_tracked_clip_exports_one_keyframe_per_tracked_frame(tmp_path, body):
    lam = body.pca()
    path, rotvecs, moves = _track(tmp_path, lam)
    out = tmp_path / "clip.glb"
    res = runner.invoke(app, ["body", "export", "--track", str(path), "-o", str(out), "--all-influences", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["pose"] == "animated" and report["keyframes"] == 3 and report["frames"] == [10, 11, 13]
    gltf = load_glb(out.read_bytes())
    times = animation_times(gltf)
    np.testing.assert_allclose(times, np.array([10, 11, 13]) / 30.0, rtol=1e-6)
    channels = gltf.animations[0].channels
    assert {(c.target.node, c.target.path) for c in channels} >= {(0, "translation"), (0, "rotation")}
    assert all(len(accessor(gltf, s.output)) == 3 for s in gltf.animations[0].samplers)
    clip_body = Body(shape_space().coefficients(lam)[0].numpy())
    for t, k, move in zip(times, (0, 1, 3), moves):
        expected, _ = pose_body(clip_body, rotvecs[k], move)
        err = np.linalg.norm(skinned_vertices(gltf, float(t)) - expected, axis=1)
        assert err.max() < 1 * MM, f"keyframe {k}: {err.max() / MM:.3f} mm"
    # the frame rate can be given
    res = runner.invoke(app, ["body", "export", "--track", str(path), "-o", str(out), "--fps", "10"])
    assert res.exit_code == 0, res.output
    np.testing.assert_allclose(animation_times(load_glb(out.read_bytes())), [1.0, 1.1, 1.3], rtol=1e-6)


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                    reason="Blender as a Python module (bpy, the `blender` extra) is not installed")
def test_blender_imports_the_animation_as_the_projects_body(tmp_path, body):
    """Blender's own glTF importer: an armature of Anny's 104 bones, the keyframes on the
    clip's frames (30 fps), and the deformed mesh on the project's body at each of them."""
    path, rotvecs, moves = _track(tmp_path, body.pca())
    frames, times, rv, translation = Track.load(path).keyframes()
    clip_body = Body(shape_space().coefficients(body.pca())[0].numpy())
    (tmp_path / "clip.glb").write_bytes(export_body(clip_body, rv, translation, times, max_influences=None))
    np.savez(tmp_path / "expected.npz", frames=frames,
             **{f"f{f}": pose_body(clip_body, r, t)[0] for f, r, t in zip(frames, rv, translation)})
    script = Path(__file__).with_name("blender_import.py")
    done = subprocess.run([sys.executable, str(script), str(tmp_path / "clip.glb"), str(tmp_path / "expected.npz"),
                           str(tmp_path / "out.json")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads((tmp_path / "out.json").read_text())
    assert result["bones"] == 104 and result["vertex_groups"] == 104 and result["modifiers"] == ["ARMATURE"]
    assert result["action_frames"] == [10.0, 13.0]
    assert max(result["max_error_mm"].values()) < 1.0, result["max_error_mm"]


def test_a_photo_fit_exports_posed_and_edited(tmp_path, body):
    """A photo's debug folder (``reshape --debug-dir``) holds body.json with the fit's pose."""
    dbg = tmp_path / "dbg"
    dbg.mkdir()
    body.save(dbg / "body.json", POSE, np.zeros(3))
    out = tmp_path / "fit.glb"
    res = runner.invoke(app, ["body", "export", "--from", str(dbg), "-o", str(out), "--all-influences", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["pose"] == "posed"
    expected, _ = pose_body(body, POSE)
    assert np.linalg.norm(skinned_vertices(load_glb(out.read_bytes())) - expected, axis=1).max() < 1 * MM
    # edited: heavier by 6 kg, in its rest pose
    res = runner.invoke(app, ["body", "export", "--from", str(dbg / "body.json"), "--weight", "+6kg", "--rest-pose",
                              "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["pose"] == "rest" and report["after"]["weight"] - report["before"]["weight"] == pytest.approx(6, abs=0.5)
    gltf = load_glb(out.read_bytes())
    v = accessor(gltf, gltf.meshes[0].primitives[0].attributes.POSITION).astype(float)
    np.testing.assert_allclose(skinned_vertices(gltf), v, atol=1e-5)        # nodes at rest
    gained = measure_mesh(v, body.rest_mesh()[1])["weight"] - body.measure()["weight"]
    assert gained == pytest.approx(6, abs=0.5)


def test_bad_requests_are_clear_errors(tmp_path):
    res = runner.invoke(app, ["body", "export", "-o", str(tmp_path / "x.obj")])
    assert res.exit_code == 2 and "x.obj" in res.output and ".glb" in res.output
    res = runner.invoke(app, ["body", "export", "--from", "a.json", "--track", "b.npz", "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 2 and "not both" in res.output
    res = runner.invoke(app, ["body", "export", "--track", "b.npz", "--rest-pose", "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 2 and "--rest-pose" in res.output
    res = runner.invoke(app, ["body", "export", "--from", str(tmp_path / "none.json"), "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 1 and "none.json" in res.output
    res = runner.invoke(app, ["body", "export", "--from", str(tmp_path), "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 1 and "without body.json" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"pca": [0.0] * shape_space().n_components, "pose": {"rotvecs": [[0, 0]]}}))
    res = runner.invoke(app, ["body", "export", "--from", str(bad), "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 1 and "bad.json" in res.output and "rotation vectors" in res.output
    (tmp_path / "t.npz").write_bytes(b"not a track")
    res = runner.invoke(app, ["body", "export", "--track", str(tmp_path / "t.npz"), "-o", str(tmp_path / "x.glb")])
    assert res.exit_code == 1 and "t.npz" in res.output
    assert not (tmp_path / "x.glb").exists()
