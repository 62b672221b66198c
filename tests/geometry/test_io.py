import numpy as np
import pytest
import trimesh

from vizcraft.geometry import ShapeFileError, load_shape, write_shape
from vizcraft.geometry.parts import split_into_parts

from tests.helpers import box_part, make_shape, simple_chair


def test_welding_joins_seam_split_vertices():
    box = trimesh.creation.box()
    box.unmerge_vertices()  # every face has its own vertices, as loaders make at UV seams
    raw = trimesh.Trimesh(box.vertices, box.faces, process=False)
    assert len(raw.split(only_watertight=False)) == 12
    parts, dropped = split_into_parts(raw.vertices, raw.faces)
    assert len(parts) == 1 and dropped == 0
    assert len(parts[0][0]) == 8


def test_components_and_open_meshes_are_kept():
    plane = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    box = trimesh.creation.box()
    box.apply_translation([5, 0, 0])
    both = trimesh.util.concatenate([plane, box])
    parts, _ = split_into_parts(both.vertices, both.faces)
    assert sorted(len(p[1]) for p in parts) == [2, 12]


def test_nan_and_degenerate_faces_are_dropped_and_counted():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4], [1, 1, 2]])  # ok, NaN, collinear, repeated index
    parts, dropped = split_into_parts(v, f)
    assert len(parts) == 1 and dropped == 3


def test_glb_round_trip_keeps_parts_names_and_geometry(tmp_path):
    shape = simple_chair()
    back = load_shape(write_shape(shape, tmp_path / "chair.glb"))
    assert [p.name for p in back.parts] == [p.name for p in shape.parts]
    for a, b in zip(shape.parts, back.parts):
        assert np.allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0), atol=1e-6)
        assert a.area == pytest.approx(b.area, rel=1e-5)


def test_ply_bakes_material_colours(tmp_path):
    shape = simple_chair()
    path = write_shape(shape, tmp_path / "chair.ply")
    mesh = trimesh.load(path, process=False)
    colours = np.unique(mesh.visual.vertex_colors[:, :3], axis=0)
    assert len(colours) == 2  # two materials
    # a single PLY mesh: parts are split by colour, then by connectivity
    back = load_shape(path)
    assert len(back.parts) == len(shape.parts)
    assert {back.materials[p.material].source for p in back.parts} == {"vertex_color"}


def test_off_and_stl_load(tmp_path):
    box = trimesh.creation.box()
    for suffix in (".off", ".stl"):
        path = tmp_path / f"box{suffix}"
        box.export(path)
        assert len(load_shape(path).parts) == 1


def test_obj_with_missing_mtl_warns_and_loads(tmp_path):
    shape = make_shape([box_part("a", [0, 0, 0], [1, 1, 1])])
    path = write_shape(shape, tmp_path / "a.obj")
    path.with_suffix(".mtl").unlink()
    back = load_shape(path)
    assert len(back.parts) == 1
    assert any("a.mtl" in w and "not found" in w for w in back.warnings)


@pytest.mark.parametrize("content,reason", [
    (b"", "empty"),
    (b"this is not a mesh at all", "cannot be read"),
])
def test_bad_files_name_the_file_and_reason(tmp_path, content, reason):
    path = tmp_path / "broken.glb"
    path.write_bytes(content)
    with pytest.raises(ShapeFileError) as info:
        load_shape(path)
    assert "broken.glb" in str(info.value) and reason in str(info.value)


def test_missing_unsupported_and_all_degenerate(tmp_path):
    with pytest.raises(ShapeFileError, match="no such file"):
        load_shape(tmp_path / "nope.glb")
    (tmp_path / "x.fbx").write_text("x")
    with pytest.raises(ShapeFileError, match="unsupported format"):
        load_shape(tmp_path / "x.fbx")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    flat.export(tmp_path / "flat.ply")
    with pytest.raises(ShapeFileError, match="no usable triangles"):
        load_shape(tmp_path / "flat.ply")


def test_write_is_atomic_and_rejects_unknown_suffix(tmp_path):
    shape = simple_chair()
    target = tmp_path / "keep.glb"
    target.write_bytes(b"user data")
    with pytest.raises(ShapeFileError):
        write_shape(shape, tmp_path / "keep.fbx")
    assert target.read_bytes() == b"user data"
    write_shape(shape, target)
    assert target.read_bytes()[:4] == b"glTF"
    assert not list(tmp_path.glob(".*.tmp"))


def test_missing_texture_warns_and_uses_base_colour(tmp_path):
    import json

    from PIL import Image

    box = trimesh.creation.box()
    box.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((8, 2)), image=Image.new("RGB", (4, 4), (255, 0, 0)))
    box.export(tmp_path / "box.gltf")
    textured = load_shape(tmp_path / "box.gltf")
    assert textured.materials[0].texture_color == pytest.approx((1.0, 0.0, 0.0, 1.0))
    doc = json.loads((tmp_path / "box.gltf").read_text())
    doc["images"] = [{"uri": "missing.png"}]
    (tmp_path / "box.gltf").write_text(json.dumps(doc))
    shape = load_shape(tmp_path / "box.gltf")
    assert shape.materials[0].texture_color is None
    assert any("texture" in w and "box.gltf" in w for w in shape.warnings)
