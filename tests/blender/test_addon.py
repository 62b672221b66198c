"""The Blender add-on: the zip ``vizcraft blender-addon`` writes, and (with ``bpy``, the
``blender`` extra) the add-on installed, enabled and driven in Blender: blend, materials, body."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import trimesh
from typer.testing import CliRunner

import vizcraft
from vizcraft.blender import ADDON_MODULE, ADDON_SOURCE, write_addon
from vizcraft.cli import app
from vizcraft.corpus import analyze_paths
from vizcraft.synthetic import make_shape, write_fixture

runner = CliRunner()
SESSION = Path(__file__).with_name("blender_session.py")
HAS_BPY = importlib.util.find_spec("bpy") is not None
# The add-on runs in Blender's Python: the standard library and Blender's own modules only.
BLENDER_MODULES = {"bpy", "bpy_extras", "mathutils"}


def test_the_zip_holds_the_addon_and_the_recorded_python(tmp_path):
    path = write_addon(tmp_path / "vizcraft_addon.zip")
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == [f"{ADDON_MODULE}/__init__.py", f"{ADDON_MODULE}/recorded.json"]
        source = zf.read(f"{ADDON_MODULE}/__init__.py").decode()
        recorded = json.loads(zf.read(f"{ADDON_MODULE}/recorded.json"))
    assert source == ADDON_SOURCE.read_text()
    assert recorded["python"] == str(Path(sys.executable).absolute())
    # the recorded Python, with the recorded folder on its PYTHONPATH, runs this very vizcraft
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if recorded["source_path"]:
        env["PYTHONPATH"] = recorded["source_path"]
    found = subprocess.run([recorded["python"], "-c", "import vizcraft; print(vizcraft.__file__)"], env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(found).resolve() == Path(vizcraft.__file__).resolve()
    assert recorded["vizcraft_version"] == vizcraft.__version__

    # Blender reads bl_info without running the module: it must be a literal
    tree = ast.parse(source)
    info = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                and any(getattr(t, "id", None) == "bl_info" for t in n.targets))
    assert info["name"] == "vizcraft" and info["blender"] >= (4, 2, 0)
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported - BLENDER_MODULES <= set(sys.stdlib_module_names), imported


def test_the_command_writes_the_zip_and_refuses_another_suffix(tmp_path):
    result = runner.invoke(app, ["blender-addon", "-o", str(tmp_path / "a.zip"), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["module"] == ADDON_MODULE and zipfile.is_zipfile(report["output"])
    bad = runner.invoke(app, ["blender-addon", "-o", str(tmp_path / "a.py")])
    assert bad.exit_code == 2 and "a.py: the add-on is a .zip file" in bad.output
    assert not (tmp_path / "a.py").exists()
    missing = runner.invoke(app, ["blender-addon", "-o", str(tmp_path / "b.zip"), "--python", str(tmp_path / "nopython")])
    assert missing.exit_code == 2 and "nopython: no such Python interpreter" in missing.output


def _strip_copy_suffix(name: str) -> str:
    """Blender names a second material ``wood`` as ``wood.001``."""
    return re.sub(r"\.\d{3}$", "", name)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_BPY, reason="bpy is not installed (the `blender` extra: pip install -e '.[blender]', "
                                        "Blender 4.2 as a Python 3.11 module, about 0.5 GB)")
def test_the_addon_blends_assigns_materials_and_imports_a_body_in_blender(tmp_path):
    # a library of two procedural models; a third, not in it, is the user's model in Blender
    for category, seed in (("chair", 0), ("table", 0)):
        write_fixture(*make_shape(category, seed), tmp_path / "library" / f"{category}{seed}.glb")
    analyze_paths([tmp_path / "library"], tmp_path / "corpus", workers=1)
    model = write_fixture(*make_shape("chair", 1), tmp_path / "model" / "chair1.glb")
    env = {**os.environ, "PYTHONPATH": str(Path(vizcraft.__file__).resolve().parents[1])}
    cli = [sys.executable, "-m", "vizcraft.cli"]
    body = tmp_path / "body.glb"
    subprocess.run([*cli, "body", "edit", "-o", str(body)], env=env, check=True, capture_output=True)
    # what the command line assigns to the model itself: the add-on must put the same on its parts
    expected = json.loads(subprocess.run(
        [*cli, "materials", "assign", str(model), "--corpus", str(tmp_path / "corpus"), "-o",
         str(tmp_path / "expected.glb"), "--json"], env=env, check=True, capture_output=True, text=True).stdout)

    config = {"zip": str(write_addon(tmp_path / "vizcraft_addon.zip")), "model": str(model),
              "corpus": str(tmp_path / "corpus"), "other": "chair0", "body": str(body)}
    (tmp_path / "config.json").write_text(json.dumps(config))
    # Blender in its own process, with its user folders (where the add-on installs) in tmp_path
    blender_env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp_path / "blender" / "scripts"),
                   "BLENDER_USER_CONFIG": str(tmp_path / "blender" / "config")}
    blender_env.pop("PYTHONPATH", None)   # the add-on finds vizcraft through what it recorded
    done = subprocess.run([sys.executable, str(SESSION), str(tmp_path / "config.json"), str(tmp_path / "out.json")],
                          env=blender_env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    seen = json.loads((tmp_path / "out.json").read_text())

    assert seen["install"] == seen["enable"] == seen["check"] == {"result": ["FINISHED"]}
    assert seen["prefs"]["python"] == str(Path(sys.executable).absolute())
    assert (tmp_path / "blender" / "scripts" / "addons" / ADDON_MODULE / "__init__.py").is_file()
    assert seen["refresh"] == {"result": ["FINISHED"]} and sorted(seen["library"]) == ["chair0", "table0"]
    assert seen["refresh_builtin"] == {"result": ["FINISHED"]} and "library:chair_00" in seen["library_builtin"]

    # blend: a new model beside the selection, under one empty, with parts of both models
    assert seen["blend"] == {"result": ["FINISHED"]}, seen["blend"]
    roots = [o for o in seen["blend_objects"] if o["parent"] is None]
    parts = [o for o in seen["blend_objects"] if o["type"] == "MESH"]
    assert len(roots) == 1 and roots[0]["type"] == "EMPTY" and "chair0" in roots[0]["name"]
    assert all(o["parent"] == roots[0]["name"] for o in parts)
    assert any(o["name"].startswith("source/") for o in parts) and any(o["name"].startswith("target/") for o in parts)
    assert min(o["x"] for o in parts) > seen["model_max_x"]   # beside the model, not over it

    # materials: every part of the user's model has the material the command line gives it
    assert seen["assign"] == {"result": ["FINISHED"]}, seen["assign"]
    assert seen["objects_added_by_assign"] == 0 and seen["selection_after_assign"] == seen["model"]
    given = {part: [_strip_copy_suffix(m) for m in mats] for part, mats in seen["materials"].items()}
    assert given == {p["part"]: [p["material"]] for p in expected["assignment"]}

    assert seen["touching_faces"] == ["upper"]

    # failures reach Blender's UI naming the command and its error
    assert "`vizcraft materials assign" in seen["bad_corpus"]["error"] and "no_such_corpus" in seen["bad_corpus"]["error"]
    assert "no_such_python: no such Python" in seen["bad_python"]["error"]
    assert "select a model first" in seen["nothing_selected"]["error"]
    # no other model: the command line gets the selection alone (and chooses a partner, or says why not)
    no_other = seen["no_other_model"]
    assert no_other == {"result": ["FINISHED"]} or re.search(r"`vizcraft blend \S+\.glb --weight", no_other["error"]), no_other

    # body: one mesh with the file's vertices, 1.69 m tall (Blender's Z up)
    assert seen["body"] == {"result": ["FINISHED"]}
    glb = trimesh.load(body, force="mesh", process=False)
    (mesh,) = seen["body_objects"]
    assert mesh["type"] == "MESH" and mesh["name"] == "body" and mesh["vertices"] == len(glb.vertices)
    assert mesh["dimensions"][2] == pytest.approx(glb.extents[1], abs=1e-3)
    assert "no such file" in seen["missing_body"]["error"]
    assert seen["disable"] == {"result": ["FINISHED"]}
    assert seen["unregistered"] == {"scene_settings": False, "panel": False}
