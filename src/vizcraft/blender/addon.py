"""vizcraft in Blender: blend the selected model with one from a library, assign it materials,
import an exported body.

This module is the add-on itself: ``vizcraft blender-addon`` (:func:`vizcraft.blender.write_addon`)
zips it as the package ``vizcraft_addon`` beside a ``recorded.json`` naming the Python that has
vizcraft. It runs inside Blender's own Python, which has neither vizcraft nor its libraries, so it
imports only ``bpy`` and the standard library, and every tool runs as the vizcraft command line
of that recorded Python in a subprocess: the selection goes out as a GLB (Blender's glTF
exporter), ``vizcraft blend ... --json`` or ``vizcraft materials assign ... --json`` writes a GLB
back, and Blender's glTF importer reads it. No vizcraft module imports this one (it needs bpy). There is no
``from __future__ import annotations``: Blender reads the property annotations as objects.

The panel is in the 3D view's sidebar (N), tab "vizcraft"; the Python and the source folder it
runs vizcraft with are in Edit > Preferences > Add-ons > vizcraft.
"""

import json
import os
import shlex
import subprocess
import tempfile
from pathlib import Path

import bpy
from bpy.props import CollectionProperty, FloatProperty, PointerProperty, StringProperty
from bpy_extras.io_utils import ImportHelper
from mathutils.bvhtree import BVHTree

bl_info = {
    "name": "vizcraft",
    "author": "vizcraft",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "View3D > Sidebar > vizcraft",
    "description": "Blend the selected model with a library model, assign it materials, import a vizcraft body",
    "category": "Import-Export",
}

RECORDED = Path(__file__).with_name("recorded.json")
# The most lines of the command line's stderr that an error message in Blender quotes.
STDERR_LINES = 12


def _recorded() -> dict:
    """What ``vizcraft blender-addon`` recorded: ``python``, ``source_path``, ``vizcraft_version``."""
    try:
        return json.loads(RECORDED.read_text())
    except (OSError, ValueError):
        return {}


class VizcraftError(Exception):
    """A vizcraft command that could not run or failed; the message names it and the reason."""


# --------------------------------------------------------------------------- the command line
def _preferences(context):
    return context.preferences.addons[__name__].preferences


def vizcraft_command(context, args: list[str]) -> tuple[list[str], dict]:
    """The command line (``python -m vizcraft.cli ARGS``) and the environment it runs in."""
    prefs = _preferences(context)
    python = bpy.path.abspath(prefs.python).strip()
    if not python:
        raise VizcraftError("no vizcraft Python set: set it in Edit > Preferences > Add-ons > vizcraft")
    if not Path(python).is_file():
        raise VizcraftError(f"{python}: no such Python (the vizcraft Python of Edit > Preferences > Add-ons > "
                            "vizcraft; run `vizcraft blender-addon` again or set it there)")
    env = dict(os.environ)
    # Blender's own Python settings must not leak into vizcraft's interpreter.
    env.pop("PYTHONHOME", None)
    env.pop("PYTHONPATH", None)
    source = bpy.path.abspath(prefs.source_path).strip()
    if source:
        env["PYTHONPATH"] = source
    env["PYTHONIOENCODING"] = "utf-8"
    return [python, "-m", "vizcraft.cli", *args], env


def run_vizcraft(context, args: list[str], expect_json: bool = True):
    """Run ``vizcraft ARGS`` and return its JSON output (or its stdout when ``expect_json`` is
    false); raises :class:`VizcraftError` naming the command and quoting its stderr on failure."""
    cmd, env = vizcraft_command(context, args)
    shown = "vizcraft " + " ".join(shlex.quote(a) for a in args)
    print(f"vizcraft add-on: running {shlex.join(cmd)}")
    context.window_manager.progress_begin(0, 1)
    try:
        done = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, encoding="utf-8", errors="replace")
    except OSError as exc:
        raise VizcraftError(f"`{shown}` could not start ({cmd[0]}: {exc})") from exc
    finally:
        context.window_manager.progress_end()
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
        detail = " | ".join(lines[-STDERR_LINES:]) or "no message on stderr"
        print(done.stderr)
        raise VizcraftError(f"`{shown}` failed (exit {done.returncode}): {detail}")
    if not expect_json:
        return done.stdout
    try:
        return json.loads(done.stdout)
    except ValueError as exc:
        raise VizcraftError(f"`{shown}` printed no JSON ({exc}): {done.stdout[:300]!r}") from exc


# --------------------------------------------------------------------------- the scene
def _settings(context):
    return context.scene.vizcraft


def _selected_model(context) -> list:
    """The selected objects and everything parented under them (a model imported from glTF is
    often an empty over its parts); fails when that holds no mesh."""
    picked = {}
    for obj in context.selected_objects:
        for o in [obj, *obj.children_recursive]:
            picked[o.name] = o
    if not any(o.type == "MESH" for o in picked.values()):
        raise VizcraftError("select a model first (one or more mesh objects, or their parent)")
    return list(picked.values())


def _model_name(objects) -> str:
    """A file-name-safe name for the model: its one root object's name, else ``selection``."""
    roots = [o for o in objects if o.parent is None or o.parent not in objects]
    name = roots[0].name if len(roots) == 1 else "selection"
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name) or "model"


def _export_glb(context, objects, path: Path, apply_modifiers: bool) -> None:
    """Write ``objects`` (and only them) as a GLB with their materials; the selection is put
    back as it was."""
    view_layer = context.view_layer
    before, active = list(context.selected_objects), view_layer.objects.active
    try:
        for o in before:
            o.select_set(False)
        for o in objects:
            o.select_set(True)
        bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", use_selection=True,
                                  export_apply=apply_modifiers, export_materials="EXPORT",
                                  export_animations=False, export_cameras=False, export_lights=False)
    finally:
        for o in objects:
            o.select_set(False)
        for o in before:
            o.select_set(True)
        view_layer.objects.active = active
    if not path.is_file():
        raise VizcraftError(f"Blender's glTF exporter wrote no {path}")


def _import_glb(context, path: Path) -> list:
    """Import a GLB with Blender's glTF importer; returns the new objects (selected)."""
    before = set(bpy.data.objects)
    result = bpy.ops.import_scene.gltf(filepath=str(path))
    if "FINISHED" not in result:
        raise VizcraftError(f"{path}: Blender's glTF importer could not read it")
    return [o for o in bpy.data.objects if o not in before]


def _select(context, objects, active) -> None:
    """Make ``objects`` the selection and ``active`` the active object."""
    for o in context.selected_objects:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    context.view_layer.objects.active = active


def _world_bounds(objects):
    """(min corner, max corner) of the objects' meshes in world space, metres."""
    points = [o.matrix_world @ v.co for o in objects if o.type == "MESH" for v in o.data.vertices]
    lo = [min(p[i] for p in points) for i in range(3)]
    hi = [max(p[i] for p in points) for i in range(3)]
    return lo, hi


def _corpus_args(context) -> list[str]:
    """``--corpus DIR`` for the panel's library, or nothing: the command line's own default."""
    corpus = bpy.path.abspath(_settings(context).corpus).strip()
    return ["--corpus", corpus] if corpus else []


def transfer_materials(targets, sources) -> int:
    """Give each polygon of the mesh objects ``targets`` the material of the nearest polygon of
    ``sources`` (world space), preferring a polygon facing the same way, so that two parts that
    touch face on face each keep their own; returns how many polygons got a material."""
    verts, polys, owner = [], [], []
    for src in sources:
        if src.type != "MESH" or not src.material_slots:
            continue
        base = len(verts)
        verts.extend(src.matrix_world @ v.co for v in src.data.vertices)
        for p in src.data.polygons:
            polys.append([base + i for i in p.vertices])
            owner.append(src.material_slots[p.material_index].material)
    if not polys:
        raise VizcraftError("the assigned model came back without materials")
    tree = BVHTree.FromPolygons(verts, polys)
    lo = [min(v[i] for v in verts) for i in range(3)]
    hi = [max(v[i] for v in verts) for i in range(3)]
    reach = 1e-3 * sum((b - a) ** 2 for a, b in zip(lo, hi)) ** 0.5
    count = 0
    for obj in targets:
        if obj.type != "MESH":
            continue
        mesh, world = obj.data, obj.matrix_world
        normal_matrix = world.to_3x3().inverted_safe().transposed()
        chosen = []
        for p in mesh.polygons:
            centre, normal = world @ p.center, (normal_matrix @ p.normal).normalized()
            hits = tree.find_nearest_range(centre, reach) or [tree.find_nearest(centre)]
            facing = [h for h in hits if h[1] is not None and h[1].dot(normal) > 0.5] or hits
            chosen.append(owner[min(facing, key=lambda h: h[3])[2]])
        used = list(dict.fromkeys(chosen))
        mesh.materials.clear()
        for m in used:
            mesh.materials.append(m)
        for slot in obj.material_slots:
            slot.link = "DATA"   # an object-linked slot would hide the mesh's new material
        index = {m: i for i, m in enumerate(used)}
        mesh.polygons.foreach_set("material_index", [index[m] for m in chosen])
        mesh.update()
        count += len(chosen)
    return count


def _remove_objects(objects) -> None:
    meshes = [o.data for o in objects if o.type == "MESH"]
    for o in objects:
        bpy.data.objects.remove(o, do_unlink=True)
    for m in meshes:
        if m.users == 0:
            bpy.data.meshes.remove(m)


# --------------------------------------------------------------------------- operators
def _object_mode(cls, context) -> bool:
    """The glTF exporter and importer work on Object Mode data (Edit Mode edits are not in
    the mesh yet)."""
    if context.mode != "OBJECT":
        cls.poll_message_set("switch to Object Mode first")
        return False
    return True


class VIZCRAFT_OT_refresh_library(bpy.types.Operator):
    """List the models of the library (the corpus folder, or the command line's default)"""

    bl_idname = "vizcraft.refresh_library"
    bl_label = "Refresh library"

    def execute(self, context):
        settings = _settings(context)
        try:
            listing = run_vizcraft(context, ["corpus", "list", *_corpus_args(context), "--json"])
        except VizcraftError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        settings.library.clear()
        for shape in listing.get("shapes", []):
            if shape.get("status", "ok") == "ok":
                settings.library.add().name = shape["name"]
        names = [item.name for item in settings.library]
        if names and settings.other not in names:
            settings.other = names[0]
        self.report({"INFO"}, f"library {listing.get('corpus') or '(built-in)'}: {len(names)} models")
        return {"FINISHED"}


class VIZCRAFT_OT_blend(bpy.types.Operator):
    """Blend the selected model towards the other model at weight w (0 = the selection, 1 = the
    other) and add the result beside it"""

    bl_idname = "vizcraft.blend"
    bl_label = "Blend"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _object_mode(cls, context)

    def execute(self, context):
        settings = _settings(context)
        other_file = bpy.path.abspath(settings.other_file).strip()
        other = other_file or settings.other.strip()
        try:
            if other_file and not Path(other_file).is_file():
                raise VizcraftError(f"{other_file}: no such model file")
            model = _selected_model(context)
            with tempfile.TemporaryDirectory(prefix="vizcraft-blend-") as tmp:
                source = Path(tmp) / f"{_model_name(model)}.glb"
                result = Path(tmp) / "blend.glb"
                _export_glb(context, model, source, apply_modifiers=True)
                # no other model: the command line chooses one (its default partner), or says why not
                report = run_vizcraft(context, ["blend", str(source), *([other] if other else []), "--weight",
                                                f"{settings.weight:.4f}", "-o", str(result), *_corpus_args(context),
                                                "--json"])
                new = _import_glb(context, result)
        except VizcraftError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        chosen = (report.get("targets") or [other])[-1]
        label = Path(other_file).stem if other_file else chosen
        root = bpy.data.objects.new(f"blend {_model_name(model)} x {label} w={settings.weight:.2f}", None)
        context.collection.objects.link(root)
        for o in new:
            if o.parent is None:
                o.parent = root
        # beside the selection, not on top of it: the blend lies where the source was
        lo, hi = _world_bounds(model)
        root.location.x = 1.25 * (hi[0] - lo[0])
        root["vizcraft_blend"] = json.dumps({k: report.get(k) for k in ("source", "targets", "parts", "checks")})
        _select(context, [root, *new], root)
        checks = report.get("checks") or {}
        verdict = "passes the plausibility checks" if checks.get("passed", True) else \
            f"fails the {', '.join(checks.get('failed', []))} check(s)"
        self.report({"INFO"} if checks.get("passed", True) else {"WARNING"},
                    f"blended with {label} at w={settings.weight:.2f}: {report.get('parts')} parts, {verdict}")
        return {"FINISHED"}


class VIZCRAFT_OT_assign_materials(bpy.types.Operator):
    """Give every part of the selected model a plausible material from the library"""

    bl_idname = "vizcraft.assign_materials"
    bl_label = "Assign materials"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _object_mode(cls, context)

    def execute(self, context):
        selected, active = list(context.selected_objects), context.view_layer.objects.active
        try:
            model = _selected_model(context)
            with tempfile.TemporaryDirectory(prefix="vizcraft-materials-") as tmp:
                query = Path(tmp) / f"{_model_name(model)}.glb"
                result = Path(tmp) / "assigned.glb"
                # the mesh as stored (no modifiers), so the result's faces match the polygons
                _export_glb(context, model, query, apply_modifiers=False)
                report = run_vizcraft(context, ["materials", "assign", str(query), "-o", str(result),
                                                *_corpus_args(context), "--json"])
                assigned = _import_glb(context, result)
            try:
                polygons = transfer_materials([o for o in model if o.type == "MESH"], assigned)
            finally:
                _remove_objects(assigned)
                _select(context, selected, active)
        except VizcraftError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        parts = report.get("assignment", [])
        summary = ", ".join(f"{p['part']}: {p['material']}" for p in parts[:6]) + (", ..." if len(parts) > 6 else "")
        self.report({"INFO"}, f"materials for {len(parts)} parts ({polygons} polygons): {summary}")
        for w in report.get("warnings", []):
            self.report({"WARNING"}, w)
        return {"FINISHED"}


class VIZCRAFT_OT_import_body(bpy.types.Operator, ImportHelper):
    """Import a body that vizcraft exported (GLB: metres, Y up)"""

    bl_idname = "vizcraft.import_body"
    bl_label = "Import body"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _object_mode(cls, context)

    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.gltf", options={"HIDDEN"})

    def execute(self, context):
        path = Path(bpy.path.abspath(self.filepath))
        try:
            if not path.is_file():
                raise VizcraftError(f"{path}: no such file")
            if path.suffix.lower() not in (".glb", ".gltf"):
                raise VizcraftError(f"{path}: not a glTF body (.glb or .gltf)")
            new = _import_glb(context, path)
            meshes = [o for o in new if o.type == "MESH"]
            if not meshes:
                _remove_objects(new)
                raise VizcraftError(f"{path}: holds no mesh")
        except VizcraftError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if len(meshes) == 1 and meshes[0].parent is None:
            meshes[0].name = path.stem   # the file's node name is a generic one (geometry_0)
        vertices = sum(len(o.data.vertices) for o in meshes)
        self.report({"INFO"}, f"imported {path.name}: {len(meshes)} mesh(es), {vertices} vertices")
        return {"FINISHED"}


class VIZCRAFT_OT_check(bpy.types.Operator):
    """Run the recorded vizcraft once and report its version"""

    bl_idname = "vizcraft.check"
    bl_label = "Check vizcraft"

    def execute(self, context):
        try:
            printed = run_vizcraft(context, ["--version"], expect_json=False).strip()
        except VizcraftError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, printed)
        return {"FINISHED"}


# --------------------------------------------------------------------------- settings, panel
class VizcraftLibraryItem(bpy.types.PropertyGroup):
    name: StringProperty()


class VizcraftSettings(bpy.types.PropertyGroup):
    corpus: StringProperty(name="Library", subtype="DIR_PATH",
                           description="An analysed vizcraft corpus (`vizcraft analyze FILES --corpus DIR`); "
                                       "empty: the command line's default")
    library: CollectionProperty(type=VizcraftLibraryItem)
    other: StringProperty(name="Other model", description="The library model to blend with; empty: the one "
                                                          "the command line chooses")
    other_file: StringProperty(name="or file", subtype="FILE_PATH",
                               description="A model file to blend with instead of a library model")
    weight: FloatProperty(name="w", min=0.0, max=1.0, default=0.5, subtype="FACTOR",
                          description="Blend weight: 0 = the selected model, 1 = the other model")


class VIZCRAFT_PT_panel(bpy.types.Panel):
    bl_label = "vizcraft"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "vizcraft"

    def draw(self, context):
        settings, layout = _settings(context), self.layout
        box = layout.box()
        box.label(text="Library")
        box.prop(settings, "corpus", text="")
        box.operator(VIZCRAFT_OT_refresh_library.bl_idname, icon="FILE_REFRESH")
        box = layout.box()
        box.label(text="Blend the selection")
        box.prop_search(settings, "other", settings, "library", text="With")
        box.prop(settings, "other_file")
        box.prop(settings, "weight", slider=True)
        box.operator(VIZCRAFT_OT_blend.bl_idname, icon="MOD_MESHDEFORM")
        box = layout.box()
        box.label(text="Materials from the library")
        box.operator(VIZCRAFT_OT_assign_materials.bl_idname, icon="MATERIAL")
        box = layout.box()
        box.label(text="Body")
        box.operator(VIZCRAFT_OT_import_body.bl_idname, icon="IMPORT")


class VizcraftPreferences(bpy.types.AddonPreferences):
    bl_idname = __name__

    python: StringProperty(name="vizcraft Python", subtype="FILE_PATH", default=_recorded().get("python", ""),
                           description="The Python interpreter that has vizcraft installed (runs python -m vizcraft.cli)")
    source_path: StringProperty(name="vizcraft source", subtype="DIR_PATH", default=_recorded().get("source_path", ""),
                                description="Put on PYTHONPATH for that Python (a source checkout); empty when "
                                            "vizcraft is installed in it")

    def draw(self, context):
        self.layout.prop(self, "python")
        self.layout.prop(self, "source_path")
        version = _recorded().get("vizcraft_version")
        if version:
            self.layout.label(text=f"written by vizcraft {version}")
        self.layout.operator(VIZCRAFT_OT_check.bl_idname)


CLASSES = (VizcraftLibraryItem, VizcraftSettings, VizcraftPreferences, VIZCRAFT_OT_refresh_library,
           VIZCRAFT_OT_blend, VIZCRAFT_OT_assign_materials, VIZCRAFT_OT_import_body, VIZCRAFT_OT_check,
           VIZCRAFT_PT_panel)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.vizcraft = PointerProperty(type=VizcraftSettings)


def unregister():
    del bpy.types.Scene.vizcraft
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
