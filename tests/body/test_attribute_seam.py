"""The body-attribute seam: every attribute table is derived from the declarations in
:mod:`vizcraft.body.attributes`, and a new attribute, registered there alone, reaches the shape
space, the editor, the CLI and the interface."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
import trimesh
import typer
import typer.main
from typer.testing import CliRunner

from vizcraft.body import attributes, shape_space as shape_space_module
from vizcraft.body.attributes import DEFAULT, AttributeRegistry, BodyAttribute, register_attribute
from vizcraft.body.cli_options import attribute_options, option_flag, option_help
from vizcraft.body.edit import SUGGESTED_LOCKS, WEIGHT_CARRIERS, Body, edit_body, parse_offset, suggested_locks
from vizcraft.body.measure import MEASURES, measure_mesh
from vizcraft.body.model import PHENOTYPES
from vizcraft.body.shape_space import ATTRIBUTES, UNITS, build_shape_space
from vizcraft.cli import app
from vizcraft.reshape.cli import body_edit
from vizcraft.ui.reshape_page import SLIDER_RANGES, slider_specs

runner = CliRunner()

# A toy attribute: the waist's height above the floor, a measure_mesh key no attribute uses.
# Registered at the end, after the phenotype attribute (muscle): mesh and phenotype columns mix.
TOY = BodyAttribute("waist_height", "cm", "Waist height", "mesh", (-8.0, 8.0, 0.5),
                    suggested_locks=("height",), example="+2cm")


def _command(registry: AttributeRegistry, fn) -> typer.Typer:
    sub = typer.Typer()
    sub.command()(attribute_options(registry)(fn))
    return sub


def _attribute_params(command) -> list:
    return [p for p in command.params if p.name in DEFAULT.names() or p.name == TOY.name]


def _click(path: list[str]):
    cmd = typer.main.get_command(app)
    for p in path:
        cmd = cmd.commands[p]
    return cmd


# -- the declarations and what is derived from them ------------------------------------------
def test_every_declaration_is_complete():
    mesh_keys = set(measure_mesh(*_cylinder()))
    for a in DEFAULT:
        assert a.problems() == [], a.name
        for f in dataclasses.fields(a):
            if f.name != "example":
                assert getattr(a, f.name) not in ("", None), (a.name, f.name)
        if a.source == "mesh":
            assert a.key in mesh_keys, a.name
        else:
            assert a.key in PHENOTYPES and a.unit == "%", a.name
    assert attributes.names() == ("height", "weight", "chest", "waist", "hips", "leg", "muscle")


def _cylinder():
    cyl = trimesh.creation.cylinder(radius=0.15, height=1.7, sections=64)
    cyl.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return cyl.vertices, cyl.faces


def test_derived_tables_cover_exactly_the_registered_attributes():
    names = DEFAULT.names()
    assert ATTRIBUTES == names
    assert list(UNITS) == list(names) and UNITS == attributes.units()
    assert list(SUGGESTED_LOCKS) == list(names)
    assert all(set(v) <= set(names) for v in SUGGESTED_LOCKS.values())
    assert set(WEIGHT_CARRIERS) <= set(names) and WEIGHT_CARRIERS
    assert list(SLIDER_RANGES) == list(names)
    assert [s[0] for s in slider_specs()] == list(names)
    assert MEASURES == tuple(a.key for a in DEFAULT if a.source == "mesh")
    for path in (["body", "edit"], ["reshape"]):
        params = _attribute_params(_click(path))
        assert [p.name for p in params] == list(names), path
        assert [p.opts for p in params] == [[option_flag(a)] for a in DEFAULT], path
        assert [p.help for p in params] == [option_help(a) for a in DEFAULT], path
    # the seven's cache key leaves the set out (the existing caches stay valid)
    assert DEFAULT.measurement() == shape_space_module._UNKEYED_ATTRIBUTES


def test_help_texts_as_declared():
    assert option_help(attributes.get("height")) == "Height, signed change with a unit (e.g. +5cm)."
    assert option_help(attributes.get("chest")) == "Chest girth, signed change with a unit."


def test_incomplete_or_inconsistent_declarations_are_refused():
    with pytest.raises(ValueError, match="unit"):
        BodyAttribute("neck", "inch", "Neck girth", "mesh", (-5, 5, 0.5))
    with pytest.raises(ValueError, match="source"):
        BodyAttribute("neck", "cm", "Neck girth", "tape", (-5, 5, 0.5))
    with pytest.raises(ValueError, match="slider"):
        BodyAttribute("neck", "cm", "Neck girth", "mesh", (0, 5, 0.5))
    with pytest.raises(ValueError, match="%"):
        BodyAttribute("age", "cm", "Age", "phenotype", (-5, 5, 1))
    with pytest.raises(ValueError, match="twice"):
        register_attribute(attributes.get("waist"))
    with pytest.raises(ValueError, match="unknown"):
        register_attribute(BodyAttribute("neck", "cm", "Neck girth", "mesh", (-5, 5, 0.5),
                                         suggested_locks=("shoulders",)))
    with pytest.raises(ValueError, match="clash"):
        attribute_options()(lambda height, attrs=None: None)


# -- a toy attribute, end to end --------------------------------------------------------------
@pytest.fixture(scope="module")
def toy_registry() -> AttributeRegistry:
    return register_attribute(TOY)


def test_registering_leaves_the_default_alone(toy_registry):
    assert toy_registry.names() == ("height", "weight", "chest", "waist", "hips", "leg", "muscle", "waist_height")
    assert TOY.name not in DEFAULT and TOY.name not in UNITS
    assert shape_space_module._space_key(800, 20, 0, toy_registry) != shape_space_module._space_key(800, 20, 0)
    relabelled = AttributeRegistry(tuple(dataclasses.replace(a, label=a.label + " (cm)") for a in DEFAULT))
    assert shape_space_module._space_key(800, 20, 0, relabelled) == shape_space_module._space_key(800, 20, 0)


def test_toy_attribute_is_a_cli_option(toy_registry):
    # the real `body edit` command, rebuilt with the toy registry
    edit_cmd = typer.main.get_command(_command(toy_registry, body_edit.__wrapped__))
    assert [p.name for p in _attribute_params(edit_cmd)] == list(toy_registry.names())
    res = runner.invoke(_command(toy_registry, body_edit.__wrapped__), ["--help"], terminal_width=200,
                        env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "--waist-height" in res.output
    assert "Waist height, signed change with a unit (e.g. +2cm)." in res.output

    seen = {}

    def probe(attrs: dict = None, lock: list[str] = typer.Option([], "--lock")):
        seen.update(attrs=attrs, lock=lock)

    res = runner.invoke(_command(toy_registry, probe), ["--waist-height", "+1in", "--weight", "-2kg"])
    assert res.exit_code == 0, res.output
    assert list(seen["attrs"]) == list(toy_registry.names())
    assert seen["attrs"]["waist_height"] == "+1in" and seen["attrs"]["height"] is None
    assert parse_offset("waist_height", seen["attrs"]["waist_height"], toy_registry) == pytest.approx(2.54)
    with pytest.raises(ValueError, match="unknown body attribute 'waist_height'"):
        parse_offset("waist_height", "+1cm")
    assert "waist_height" in inspect.signature(attribute_options(toy_registry)(probe)).parameters


def test_toy_attribute_is_a_slider_and_suggests_locks(toy_registry):
    assert slider_specs(toy_registry)[7] == ("waist_height", "waist_height (cm)", -8.0, 8.0, 0.5)
    assert toy_registry.suggested_locks()["waist_height"] == ("height",)
    assert suggested_locks({"waist_height": 2.0}, registry=toy_registry) == ["height"]
    assert suggested_locks({"waist_height": 2.0, "waist": -3.0}, registry=toy_registry) == ["chest", "height", "hips"]


def test_toy_attribute_in_a_shape_space_and_an_edit(toy_registry):
    # a small population: the attribute maps the full space is built with, in seconds
    space = build_shape_space(n=48, n_components=8, progress=False, registry=toy_registry)
    assert space.registry is toy_registry
    assert space.attributes.shape[1] == space.to_attributes.shape[0] == len(toy_registry)
    assert space.to_shape.shape == (8, len(toy_registry) + 1)
    muscle = space.attributes[:, toy_registry.index("muscle")]
    assert ((muscle >= 0) & (muscle <= 100)).all()        # 100 x a phenotype, not a mesh girth
    body = Body(space.mean_coefficients.copy())
    before = body.measure(space)
    assert list(before) == list(toy_registry.names())
    v, f = body.rest_mesh()
    assert before["waist_height"] == pytest.approx(measure_mesh(v, f)["waist_height"])

    # (the waist's height moves in steps of the 4 mm section planes: unlocked, the height
    # follows it as in the population; held, it would leave too little to move)
    r = edit_body(body, {"waist_height": 2.0}, space=space, before=before)
    assert r.after["waist_height"] - r.before["waist_height"] == pytest.approx(2.0, abs=0.25)
    assert r.after["height"] - r.before["height"] > 1.0
    # the phenotype attribute, no longer last, is found by its source
    r = edit_body(body, {"muscle": 10.0}, locks=["height"], space=space, before=before)
    assert r.after["muscle"] - r.before["muscle"] == pytest.approx(10.0, abs=0.25)
    assert r.body.muscle == pytest.approx(r.after["muscle"])
