"""Reading shapes from mesh/scene files and writing them back, with materials.

In: glTF/GLB, OBJ+MTL, PLY, OFF, STL (through trimesh). Out: GLB, OBJ+MTL, PLY (colours
baked into vertex colours). Every scene node's geometry is welded and split into connected
components (:mod:`vizcraft.geometry.parts`), so each part has one material; open meshes
are kept.

Materials come straight from the file where trimesh would lose information: glTF material
JSON (including ``KHR_materials_pbrSpecularGlossiness``) and MTL text are parsed here.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from ..fileio import atomic_path
from .material import Material, mtl_safe_name, parse_mtl
from .parts import split_into_parts
from .shape import Part, Shape, triangle_areas

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".off", ".stl")
WRITE_SUFFIXES = (".glb", ".obj", ".ply")


class ShapeFileError(ValueError):
    """A mesh file that cannot be used; the message names the file and the reason."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


# ---------------------------------------------------------------------------- reading
def load_shape(path, name: str | None = None) -> Shape:
    """Load a mesh or scene file as a :class:`Shape` of single-material parts.

    Parameters
    ----------
    path : str or Path
        A ``.glb``, ``.gltf``, ``.obj``, ``.ply``, ``.off`` or ``.stl`` file.
    name : str, optional
        The shape's name (default: the file stem).

    Raises
    ------
    ShapeFileError
        Unreadable, unsupported, empty or fully degenerate files; the message names the
        file and the reason.
    """
    path = Path(path)
    if not path.is_file():
        raise ShapeFileError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ShapeFileError(path, f"unsupported format {suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    if path.stat().st_size == 0:
        raise ShapeFileError(path, "file is empty")
    warnings: list[str] = []
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise ShapeFileError(path, f"cannot be read as {suffix[1:].upper()} ({type(exc).__name__}: {exc})") from exc

    materials_by_geometry = _file_materials(path, scene, warnings)
    materials: list[Material] = []
    material_index: dict[Material, int] = {}
    parts: list[Part] = []
    n_dropped = 0
    parents = scene.graph.transforms.parents
    geometry_order = {g: i for i, g in enumerate(scene.geometry)}
    nodes = sorted(scene.graph.nodes_geometry, key=lambda n: (geometry_order.get(scene.graph[n][1], 0), str(n)))
    for node in nodes:
        transform, geom_name = scene.graph[node]
        node_name = _source_node_name(node, parents, scene)
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        vertices = np.asarray(geom.vertices, dtype=np.float64)
        vertices = trimesh.transformations.transform_points(vertices, transform)
        faces = np.asarray(geom.faces, dtype=np.int64)
        if geom_name in materials_by_geometry:
            groups = [(materials_by_geometry[geom_name], np.arange(len(faces)))]
        else:  # no material record: one material per vertex/face colour (PLY, OFF...)
            groups = _color_groups(geom, geom_name)
        face_colors = _texture_face_colors(geom)
        if face_colors is None:
            for material, _ in groups:
                if material.has_texture:
                    warnings.append(f"{path}: the texture of material {material.name!r} is missing or unreadable; "
                                    "its parts use the base colour")
        pieces = []
        for material, face_subset in groups:
            found, dropped = split_into_parts(vertices, faces[face_subset])
            n_dropped += dropped
            pieces.extend((material, pv, pf, face_subset[ids], areas) for pv, pf, ids, areas in found)
        for k, (m, pv, pf, face_ids, areas) in enumerate(pieces):
            if face_colors is not None:
                m = m.with_texture_color(_dominant_color(face_colors[face_ids], pv, pf))
            if m not in material_index:
                material_index[m] = len(materials)
                materials.append(m)
            part_name = node_name if len(pieces) == 1 else f"{node_name}#{k}"
            part = Part(part_name, pv, pf, material_index[m], node_name)
            part.__dict__["face_areas"] = areas  # fills the cached property: computed once
            parts.append(part)
    if n_dropped:
        warnings.append(f"{path}: dropped {n_dropped} degenerate or non-finite triangles")
    if not parts:
        reason = "no usable triangles (empty, all faces degenerate, or all vertices NaN)"
        raise ShapeFileError(path, reason)
    _make_names_unique(parts)
    return Shape(name or path.stem, parts, materials, str(path), warnings)


def _source_node_name(node: str, parents: dict, scene: trimesh.Scene) -> str:
    """The file's node name: trimesh gives each primitive of a multi-primitive glTF mesh a
    child node ``<node>_<6 hex>`` of the real node."""
    parent = parents.get(node)
    if parent is not None and parent != scene.graph.base_frame and str(node).startswith(f"{parent}_"):
        suffix = str(node)[len(str(parent)) + 1:]
        if len(suffix) == 6 and all(ch in "0123456789abcdef" for ch in suffix):
            return str(parent)
    return str(node)


def _make_names_unique(parts: Sequence[Part]) -> None:
    seen: dict[str, int] = {}
    for p in parts:
        if p.name in seen:
            seen[p.name] += 1
            p.name = f"{p.name}~{seen[p.name]}"
        else:
            seen[p.name] = 0


def read_gltf_json(path) -> dict:
    """The JSON document of a ``.gltf`` or ``.glb`` file (binary chunks not read)."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(12)
        if head[:4] == b"glTF":
            length, kind = struct.unpack("<II", fh.read(8))
            if kind != 0x4E4F534A:  # "JSON"
                raise ShapeFileError(path, "GLB without a JSON chunk first")
            return json.loads(fh.read(length).decode("utf-8"))
        return json.loads((head + fh.read()).decode("utf-8"))


def _file_materials(path: Path, scene: trimesh.Scene, warnings: list[str]) -> dict[str, Material]:
    """Materials per trimesh geometry name, parsed from the file itself."""
    suffix = path.suffix.lower()
    if suffix in (".glb", ".gltf"):
        doc = read_gltf_json(path)
        gl_materials = doc.get("materials", [])
        # trimesh makes one geometry per primitive, in file order
        primitive_materials = [
            p.get("material") for m in doc.get("meshes", []) for p in m.get("primitives", [])
        ]
        names = list(scene.geometry.keys())
        out = {}
        if len(names) == len(primitive_materials):
            for gname, mi in zip(names, primitive_materials):
                if mi is not None and mi < len(gl_materials):
                    out[gname] = Material.from_gltf(gl_materials[mi], name=gl_materials[mi].get("name") or f"material_{mi}")
                else:
                    out[gname] = Material(name="default")
        else:  # fall back to matching by material name
            by_name = {m.get("name"): m for m in gl_materials}
            for gname, geom in scene.geometry.items():
                mat = getattr(getattr(geom, "visual", None), "material", None)
                if mat is not None and getattr(mat, "name", None) in by_name:
                    out[gname] = Material.from_gltf(by_name[mat.name])
        return out
    if suffix == ".obj":
        return _obj_materials(path, scene, warnings)
    return {}


def _obj_materials(path: Path, scene: trimesh.Scene, warnings: list[str]) -> dict[str, Material]:
    text = path.read_text(errors="replace")
    libs = [line.split(None, 1)[1].strip() for line in text.splitlines() if line.startswith("mtllib") and len(line.split()) > 1]
    parsed: dict[str, Material] = {}
    for lib in libs:
        mtl = path.parent / lib
        if mtl.is_file():
            parsed.update(parse_mtl(mtl.read_text(errors="replace")))
        else:
            warnings.append(f"{path}: material library {lib!r} not found; parts get a default grey material")
    out = {}
    for gname, geom in scene.geometry.items():
        mat = getattr(getattr(geom, "visual", None), "material", None)
        mname = getattr(mat, "name", None)
        if mname in parsed:
            out[gname] = parsed[mname]
        elif mname is not None and mtl_safe_name(mname) in parsed:
            out[gname] = parsed[mtl_safe_name(mname)]
    return out


def _color_groups(geom: trimesh.Trimesh, geom_name: str) -> list[tuple[Material, np.ndarray]]:
    """Faces grouped by colour, one material each, for files without material records."""
    visual = geom.visual
    kind = getattr(visual, "kind", None)
    if kind not in ("vertex", "face"):
        return [(Material(name="default"), np.arange(len(geom.faces)))]
    if kind == "face":
        colors = np.asarray(visual.face_colors, dtype=np.int64)
    else:  # a face takes its vertices' mean colour
        colors = np.round(np.asarray(visual.vertex_colors, dtype=np.float64)[geom.faces].mean(axis=1)).astype(np.int64)
    keys = colors @ np.array([1 << 24, 1 << 16, 1 << 8, 1], dtype=np.int64)
    uniq, inverse = np.unique(keys, return_inverse=True)
    groups = []
    for g in range(len(uniq)):
        faces = np.flatnonzero(inverse == g)
        rgba = colors[faces[0]] / 255.0
        material = Material.from_metallic_roughness(
            f"{geom_name}_color{g}" if len(uniq) > 1 else f"{geom_name}_color",
            (*srgb_to_linear(rgba[:3]), rgba[3]), 0.0, 0.8, source="vertex_color")
        groups.append((material, faces))
    return groups


def _texture_face_colors(geom: trimesh.Trimesh) -> np.ndarray | None:
    """(m, 4) linear RGBA the base-colour texture gives each face at its centroid UV."""
    visual = geom.visual
    material = getattr(visual, "material", None)
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    uv = getattr(visual, "uv", None)
    if image is None or uv is None or len(uv) != len(geom.vertices):
        return None
    centroid_uv = np.asarray(uv, dtype=np.float64)[geom.faces].mean(axis=1)
    colors = trimesh.visual.color.uv_to_color(centroid_uv, image).astype(np.float64) / 255.0
    colors[:, :3] = srgb_to_linear(colors[:, :3])
    return colors


def _dominant_color(face_colors: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The area-weighted most common colour (palette textures are piecewise constant)."""
    quantised = np.round(face_colors * 255).astype(np.int64)
    keys = quantised @ np.array([1 << 24, 1 << 16, 1 << 8, 1], dtype=np.int64)
    uniq, inverse = np.unique(keys, return_inverse=True)
    weight = np.bincount(inverse, weights=triangle_areas(vertices, faces) + 1e-30)
    best = int(np.argmax(weight))
    return face_colors[inverse == best].mean(axis=0)


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


# ---------------------------------------------------------------------------- writing
def write_shape(shape: Shape, path) -> Path:
    """Write ``shape`` to ``path``: ``.glb`` (default), ``.obj`` (+ ``.mtl``) or ``.ply``.

    Every part becomes a named node with its material (GLB, OBJ); PLY bakes each part's
    display colour into vertex colours. Files are written atomically.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".glb":
        _write_glb(shape, path)
    elif suffix == ".obj":
        _write_obj(shape, path)
    elif suffix == ".ply":
        _write_ply(shape, path)
    else:
        raise ShapeFileError(path, f"cannot write {suffix!r}: use .glb, .obj or .ply")
    return path


def _write_glb(shape: Shape, path: Path) -> None:
    """GLB with one mesh (one primitive) and one named node per part."""
    blobs: list[bytes] = []
    offset = 0
    views, accessors, meshes, nodes = [], [], [], []

    def add_view(data: bytes, target: int) -> int:
        nonlocal offset
        pad = (-len(data)) % 4
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data), "target": target})
        blobs.append(data + b"\x00" * pad)
        offset += len(data) + pad
        return len(views) - 1

    for part in shape.parts:
        v = np.ascontiguousarray(part.vertices, dtype=np.float32)
        f = np.ascontiguousarray(part.faces, dtype=np.uint32)
        pos_view = add_view(v.tobytes(), 34962)
        idx_view = add_view(f.tobytes(), 34963)
        accessors.append({"bufferView": pos_view, "componentType": 5126, "count": len(v),
                          "type": "VEC3", "min": v.min(0).tolist(), "max": v.max(0).tolist()})
        accessors.append({"bufferView": idx_view, "componentType": 5125, "count": int(f.size), "type": "SCALAR"})
        meshes.append({"name": part.name, "primitives": [
            {"attributes": {"POSITION": len(accessors) - 2}, "indices": len(accessors) - 1,
             "material": int(part.material), "mode": 4}]})
        nodes.append({"name": part.name, "mesh": len(meshes) - 1})
    materials = [m.to_gltf() for m in shape.materials]
    used_ext = sorted({k for m in materials for k in m.get("extensions", {})})
    doc = {
        "asset": {"version": "2.0", "generator": "vizcraft"},
        "scene": 0,
        "scenes": [{"name": shape.name, "nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": offset}],
    }
    if used_ext:
        doc["extensionsUsed"] = used_ext
    json_bytes = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    json_bytes += b" " * ((-len(json_bytes)) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(json_bytes) + 8 + len(binary)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<II", len(json_bytes), 0x4E4F534A))
        fh.write(json_bytes)
        fh.write(struct.pack("<II", len(binary), 0x004E4942))
        fh.write(binary)


def _write_obj(shape: Shape, path: Path) -> None:
    """OBJ with one ``o`` group per part and an MTL of Phong views (names made unique)."""
    mtl_path = path.with_suffix(".mtl")
    names, seen = [], set()
    for i, m in enumerate(shape.materials):
        n = mtl_safe_name(m.name)
        n = n if n not in seen else f"{n}_{i}"
        seen.add(n)
        names.append(n)
    chunks = [f"# vizcraft: {shape.name}\nmtllib {mtl_path.name}\n"]
    base = 1
    for part in shape.parts:
        chunks.append(f"o {mtl_safe_name(part.name)}\nusemtl {names[part.material]}\n")
        chunks.append(_format_rows("v", part.vertices, "%.9g"))
        chunks.append(_format_rows("f", part.faces + base, "%d"))
        base += len(part.vertices)
    mtl = "".join(m.to_mtl().replace(f"newmtl {mtl_safe_name(m.name)}\n", f"newmtl {n}\n", 1) + "\n"
                  for m, n in zip(shape.materials, names))
    with atomic_path(mtl_path) as tmp:
        tmp.write_text(mtl)
    with atomic_path(path) as tmp:
        tmp.write_text("".join(chunks))


def _format_rows(prefix: str, rows: np.ndarray, fmt: str) -> str:
    if len(rows) == 0:
        return ""
    template = prefix + (" " + fmt) * rows.shape[1] + "\n"
    return "".join(template % tuple(r) for r in rows.tolist())


def _write_ply(shape: Shape, path: Path) -> None:
    meshes = []
    for part in shape.parts:
        rgba = np.asarray(shape.materials[part.material].display_color, dtype=np.float64)
        srgb = np.concatenate([linear_to_srgb(rgba[:3]), rgba[3:]])
        colors = np.tile(np.round(srgb * 255).astype(np.uint8), (len(part.vertices), 1))
        meshes.append(trimesh.Trimesh(part.vertices, part.faces, vertex_colors=colors, process=False))
    merged = trimesh.util.concatenate(meshes)
    with atomic_path(path) as tmp:
        tmp.write_bytes(trimesh.exchange.ply.export_ply(merged, encoding="binary", vertex_normal=False))
