"""Drives the vizcraft add-on in Blender-as-a-module (``bpy``), as a user would in the sidebar
panel, and writes what the scene holds after each step as JSON.

Run by tests/blender/test_addon.py in its own process: Blender's state is process-wide, and its
user-scripts folder (where ``addon_install`` puts the add-on) is read from
``BLENDER_USER_SCRIPTS`` when ``bpy`` is imported. Usage: ``python blender_session.py CONFIG OUT``,
CONFIG a JSON object with ``zip``, ``model``, ``corpus``, ``other`` and ``body``.
"""

import json
import os
import sys
from pathlib import Path

import bpy


def call(op, **kwargs) -> dict:
    """Run an operator; an ERROR report raises RuntimeError in bpy, whose text we keep."""
    try:
        return {"result": sorted(op(**kwargs))}
    except RuntimeError as exc:
        return {"error": str(exc)}


def polygon_materials(obj) -> list:
    if not obj.material_slots:
        return []
    return sorted({obj.material_slots[p.material_index].material.name for p in obj.data.polygons
                   if obj.material_slots[p.material_index].material is not None})


def touching_faces() -> list:
    """Materials a cube gets from two result cubes stacked face on face (the upper one 10 um
    higher, as a float32 round trip may leave it): its bottom face lies on the lower cube's
    top face, yet faces the other way, so it keeps the upper cube's material."""
    import vizcraft_addon

    def cube(z, material):
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, z))
        obj = bpy.context.active_object
        if material:
            obj.data.materials.append(bpy.data.materials.new(material))
        return obj

    lower, upper, target = cube(0.5, "lower"), cube(1.5 + 1e-5, "upper"), cube(1.5, None)
    vizcraft_addon.transfer_materials([target], [lower, upper])
    return polygon_materials(target)


def main(config_path: str, out_path: str) -> None:
    config = json.loads(Path(config_path).read_text())
    out = {}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out["install"] = call(bpy.ops.preferences.addon_install, filepath=config["zip"])
    out["enable"] = call(bpy.ops.preferences.addon_enable, module="vizcraft_addon")
    prefs = bpy.context.preferences.addons["vizcraft_addon"].preferences
    out["prefs"] = {"python": prefs.python, "source_path": prefs.source_path}
    out["check"] = call(bpy.ops.vizcraft.check)

    bpy.ops.import_scene.gltf(filepath=config["model"])
    model = [o for o in bpy.context.selected_objects if o.type == "MESH"]
    out["model"] = sorted(o.name for o in model)

    settings = bpy.context.scene.vizcraft
    settings.corpus = ""                      # no library folder: the built-in blend library
    out["refresh_builtin"] = call(bpy.ops.vizcraft.refresh_library)
    out["library_builtin"] = [item.name for item in settings.library]
    settings.corpus = config["corpus"]
    out["refresh"] = call(bpy.ops.vizcraft.refresh_library)
    out["library"] = [item.name for item in settings.library]
    settings.other = config["other"]
    settings.weight = 0.5
    before = set(bpy.data.objects)
    out["blend"] = call(bpy.ops.vizcraft.blend)
    new = [o for o in bpy.data.objects if o not in before]
    out["blend_objects"] = [{"name": o.name, "type": o.type, "parent": o.parent.name if o.parent else None,
                             "x": (o.matrix_world @ o.data.vertices[0].co).x if o.type == "MESH" else None}
                            for o in new]
    out["model_max_x"] = max((o.matrix_world @ v.co).x for o in model for v in o.data.vertices)
    out["model_min_x"] = min((o.matrix_world @ v.co).x for o in model for v in o.data.vertices)

    # materials: the model as a user's untextured one, every part selected
    for o in bpy.context.selected_objects:
        o.select_set(False)
    for o in model:
        o.data.materials.clear()
        o.select_set(True)
    bpy.context.view_layer.objects.active = model[0]
    n_objects = len(bpy.data.objects)
    out["assign"] = call(bpy.ops.vizcraft.assign_materials)
    out["objects_added_by_assign"] = len(bpy.data.objects) - n_objects
    out["materials"] = {o.name: polygon_materials(o) for o in model}
    out["selection_after_assign"] = sorted(o.name for o in bpy.context.selected_objects)

    # failures reach the user as an error naming the command and the reason
    settings.corpus = str(Path(config["corpus"]).parent / "no_such_corpus")
    out["bad_corpus"] = call(bpy.ops.vizcraft.assign_materials)
    settings.corpus = config["corpus"]
    python = prefs.python
    prefs.python = str(Path(config["corpus"]).parent / "no_such_python")
    out["bad_python"] = call(bpy.ops.vizcraft.blend)
    prefs.python = python
    settings.other = ""
    out["no_other_model"] = call(bpy.ops.vizcraft.blend)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    out["nothing_selected"] = call(bpy.ops.vizcraft.blend)

    before = set(bpy.data.objects)
    out["body"] = call(bpy.ops.vizcraft.import_body, filepath=config["body"])
    out["body_objects"] = [{"name": o.name, "type": o.type, "vertices": len(o.data.vertices) if o.type == "MESH" else 0,
                            "dimensions": list(o.dimensions)} for o in bpy.data.objects if o not in before]
    out["missing_body"] = call(bpy.ops.vizcraft.import_body, filepath=config["body"] + ".missing.glb")
    out["touching_faces"] = touching_faces()
    out["disable"] = call(bpy.ops.preferences.addon_disable, module="vizcraft_addon")
    out["unregistered"] = {"scene_settings": hasattr(bpy.types.Scene, "vizcraft"),
                           "panel": hasattr(bpy.types, "VIZCRAFT_PT_panel")}
    Path(out_path).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
    # bpy 4.2 as a module crashes (SIGSEGV) in its own teardown at interpreter exit once the
    # glTF add-on has run (a bare `bpy.ops.import_scene.gltf(...)` script does too), so the
    # session ends here, its output written, without that teardown
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
