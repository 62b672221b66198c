import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from vizcraft.cli import app
from vizcraft.geometry import write_shape

from tests.helpers import simple_chair

runner = CliRunner()

COMMANDS = [["analyze"], ["corpus", "list"], ["corpus", "show"], ["render"], ["fixtures"], ["demo"], ["blend"], ["blender-addon"],
            ["brush"], ["blend-matrix"], ["crowd"], ["live"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c))
def test_every_subcommand_has_help(cmd):
    result = runner.invoke(app, [*cmd, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output


@pytest.fixture
def corpus(tmp_path):
    models = tmp_path / "models"
    write_shape(simple_chair(), models / "furniture" / "chair.glb")
    corpus = tmp_path / "corpus"
    result = runner.invoke(app, ["analyze", str(models), "--corpus", str(corpus), "--workers", "1", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    assert payload["version"] == 1 and payload["analysed"] == 1
    assert payload["shapes"][0]["name"] == "furniture/chair"
    return corpus


def test_list_and_show_json(corpus):
    listing = json.loads(runner.invoke(app, ["corpus", "list", "--corpus", str(corpus), "--json"]).stdout)
    assert [s["name"] for s in listing["shapes"]] == ["furniture/chair"]
    shown = json.loads(runner.invoke(app, ["corpus", "show", "furniture/chair", "--corpus", str(corpus), "--json"]).stdout)
    assert shown["symmetry"]["kind"] == "reflection"
    assert len(shown["parts"]) == 6
    assert sum(c["in_contact"] for c in shown["contacts"]) == 5
    assert shown["hierarchy"][0]["nodes"][0]["parts"] == list(range(6))


def test_show_unknown_shape_suggests_names(corpus):
    result = runner.invoke(app, ["corpus", "show", "chair", "--corpus", str(corpus)])
    assert result.exit_code == 1
    assert "furniture/chair" in result.output


def test_render_by_level_and_material(corpus, tmp_path):
    out = tmp_path / "r.png"
    result = runner.invoke(app, ["render", "furniture/chair", "--corpus", str(corpus), "--color-by", "level:-1",
                                 "-o", str(out), "--size", "128", "--json"])
    assert result.exit_code == 0, result.output
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (128, 128, 3)
    colours = {tuple(c) for c in img.reshape(-1, 3)[::7]}
    assert len(colours) > 20  # shaded, several nodes
    bad = runner.invoke(app, ["render", "furniture/chair", "--corpus", str(corpus), "--color-by", "level:x", "-o", str(out)])
    assert bad.exit_code == 2 and "must be an integer" in bad.output


def test_render_a_mesh_file_directly(tmp_path):
    path = write_shape(simple_chair(), tmp_path / "c.glb")
    out = tmp_path / "c.png"
    assert runner.invoke(app, ["render", str(path), "-o", str(out), "--size", "96"]).exit_code == 0
    assert out.is_file()


def test_missing_inputs_give_clear_errors(tmp_path):
    r = runner.invoke(app, ["analyze", str(tmp_path / "nothing"), "--corpus", str(tmp_path / "c")])
    assert r.exit_code == 1 and "nothing" in r.output
    r = runner.invoke(app, ["corpus", "list", "--corpus", str(tmp_path)])
    assert r.exit_code == 1 and "not a vizcraft corpus" in r.output
