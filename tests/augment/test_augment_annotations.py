"""Pose annotation files for ``vizcraft augment``: COCO and LSP reading, writing, conversion,
checks and errors (small synthetic files in tmp_path), plus the real mmpose COCO test file
when ../shared/data is present."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import Image
from pycocotools import mask as coco_mask

from vizcraft.augment.annotations import (
    COCO_JOINTS,
    LSP_JOINTS,
    AnnotationError,
    ImageAnnotations,
    PersonAnnotation,
    convert,
    load_annotations,
    skip_reason,
    write_coco,
    write_lsp,
)
from vizcraft.augment.coco import segmentation_mask

from tests.helpers import SHARED_DATA

DATA = SHARED_DATA
REAL_COCO = DATA / "images" / "mmpose_testdata" / "coco" / "test_coco.json"


def make_image(path: Path, width=200, height=300) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((height, width, 3), 128, np.uint8)).save(path)
    return path


def standing(layout="coco", dx=0.0, scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    """A standing person 200 px tall inside a 200 x 300 image: (J, 2) joints, (J,) visibility 2."""
    pos = {
        "nose": (100, 40), "left_eye": (104, 36), "right_eye": (96, 36), "left_ear": (110, 38),
        "right_ear": (90, 38), "left_shoulder": (125, 70), "right_shoulder": (75, 70),
        "left_elbow": (135, 110), "right_elbow": (65, 110), "left_wrist": (140, 150),
        "right_wrist": (60, 150), "left_hip": (115, 150), "right_hip": (85, 150),
        "left_knee": (117, 200), "right_knee": (83, 200), "left_ankle": (118, 240),
        "right_ankle": (82, 240), "neck": (100, 65), "head_top": (100, 20),
    }
    names = COCO_JOINTS if layout == "coco" else LSP_JOINTS
    j = np.array([pos[n] for n in names], float) * scale + [dx, 0]
    return j, np.full(len(names), 2)


def coco_file(tmp_path: Path) -> Path:
    """Two images: one with two people (plus an empty crowd annotation), one with none."""
    make_image(tmp_path / "a.jpg")
    make_image(tmp_path / "images" / "b.jpg", 160, 120)  # found in the images/ subfolder
    j1, v1 = standing()
    v1[[3, 4]] = 0  # ears not labelled
    v1[9] = 1  # left wrist occluded
    j2, v2 = standing(dx=10.0, scale=0.8)

    def kp(j, v):
        return [c for (x, y), vv in zip(j, v) for c in ((x, y, int(vv)) if vv else (0, 0, 0))]

    data = {
        "info": {"description": "test"},
        "images": [{"id": 7, "file_name": "a.jpg", "width": 200, "height": 300},
                   {"id": 9, "file_name": "b.jpg", "width": 160, "height": 120}],
        "annotations": [
            {"id": 101, "image_id": 7, "category_id": 1, "keypoints": kp(j1, v1),
             "num_keypoints": 15, "bbox": [50.0, 10.0, 100.0, 240.0], "area": 24000.0,
             "iscrowd": 0, "segmentation": [[50, 10, 150, 10, 150, 250]], "note": "first"},
            {"id": 102, "image_id": 7, "category_id": 1, "keypoints": kp(j2, v2),
             "num_keypoints": 17, "bbox": [55.0, 15.0, 95.0, 180.0], "area": 17100.0,
             "iscrowd": 0},
            {"id": 103, "image_id": 7, "category_id": 1, "keypoints": [0] * 51,
             "num_keypoints": 0, "bbox": [0, 0, 5, 5], "area": 25, "iscrowd": 1},
        ],
        "categories": [{"id": 1, "name": "person", "keypoints": list(COCO_JOINTS),
                        "skeleton": [[16, 14]]}],
    }
    path = tmp_path / "ann.json"
    path.write_text(json.dumps(data))
    return path


# --------------------------------------------------------------------------- COCO


def test_coco_load_and_round_trip(tmp_path):
    path = coco_file(tmp_path)
    ims = load_annotations(path)
    assert [im.file_name for im in ims] == ["a.jpg", "b.jpg"]
    assert ims[1].path == tmp_path / "images" / "b.jpg"
    assert (ims[1].width, ims[1].height, ims[1].people) == (160, 120, [])
    a = ims[0]
    assert (a.id, a.width, a.height) == (7, 200, 300)
    assert [p.id for p in a.people] == [101, 102]  # the empty crowd annotation is dropped
    p = a.people[0]
    assert p.layout == "coco" and p.names == COCO_JOINTS
    assert p.joints.shape == (17, 2) and p.visibility.shape == (17,)
    assert p.visibility[COCO_JOINTS.index("left_ear")] == 0
    assert p.visibility[COCO_JOINTS.index("left_wrist")] == 1
    np.testing.assert_array_equal(p.joints[COCO_JOINTS.index("right_wrist")], [60, 150])
    assert p.bbox == (50.0, 10.0, 100.0, 240.0)
    assert p.extra == {"segmentation": [[50, 10, 150, 10, 150, 250]], "note": "first"}

    out = write_coco(tmp_path / "out" / "again.json", ims)
    back = load_annotations(out, images=tmp_path)
    assert len(back) == 2 and back[1].people == [] and back[1].id == 9
    for p0, p1 in zip(ims[0].people, back[0].people):
        np.testing.assert_array_equal(p0.joints, p1.joints)
        np.testing.assert_array_equal(p0.visibility, p1.visibility)
        assert (p0.bbox, p0.id, p0.extra) == (p1.bbox, p1.id, p1.extra)
    raw = json.loads(out.read_text())
    ann = raw["annotations"][0]
    assert ann["num_keypoints"] == 15 and ann["iscrowd"] == 0
    assert ann["area"] == pytest.approx(100.0 * 240.0)
    assert raw["categories"][0]["keypoints"] == list(COCO_JOINTS)


def test_write_coco_assigns_ids_and_converts_lsp(tmp_path):
    make_image(tmp_path / "x.jpg")
    j, v = standing("lsp")
    im = ImageAnnotations("x.jpg", tmp_path / "x.jpg", 200, 300,
                          [PersonAnnotation(j, v, "lsp"), PersonAnnotation(j + 1, v, "lsp", id=5)])
    out = write_coco(tmp_path / "o.json", [im])
    raw = json.loads(out.read_text())
    assert raw["images"][0]["id"] == 1
    assert sorted(a["id"] for a in raw["annotations"]) == [5, 6]
    back = load_annotations(out)[0].people[0]
    assert back.layout == "coco"
    for name in ("left_wrist", "right_knee", "right_shoulder"):
        np.testing.assert_array_equal(back.joints[COCO_JOINTS.index(name)],
                                      j[LSP_JOINTS.index(name)])
    assert back.visibility[COCO_JOINTS.index("nose")] == 0


def test_coco_with_lsp_names_mmpose_style(tmp_path):
    make_image(tmp_path / "a.jpg")
    j, v = standing("lsp")
    v[LSP_JOINTS.index("head_top")] = 1
    # categories list the LSP names in another order (and "head top" spelled with a space)
    order = list(reversed(range(14)))
    names = [LSP_JOINTS[i].replace("head_top", "head top") for i in order]
    kp = [c for i in order for c in (*j[i], int(v[i]))]
    (tmp_path / "lsp_coco.json").write_text(json.dumps({
        "images": [{"id": 1, "file_name": "a.jpg", "width": 200, "height": 300}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "keypoints": kp}],
        "categories": [{"id": 1, "name": "person", "keypoints": names}]}))
    p = load_annotations(tmp_path / "lsp_coco.json")[0].people[0]
    assert p.layout == "lsp"
    np.testing.assert_array_equal(p.joints, j)
    assert p.visibility[LSP_JOINTS.index("head_top")] == 1


# --------------------------------------------------------------------------- LSP


def lsp_people(n):
    people = []
    for i in range(n):
        j, _ = standing("lsp", dx=5.0 * i)
        visible = np.ones(14, bool)
        visible[LSP_JOINTS.index("left_wrist")] = False
        people.append((j, visible))
    return people


@pytest.mark.parametrize("extended", [False, True], ids=["lsp_3x14xN", "lspet_14x3xN"])
def test_lsp_mat_both_shapes(tmp_path, extended):
    n = 3
    people = lsp_people(n)
    if extended:  # (14, 3, N): x, y, visible (1) / not (0)
        arr = np.stack([np.column_stack([j, vis.astype(float)]) for j, vis in people], -1)
        names = [f"im{i + 1:05d}.jpg" for i in range(n)]
    else:  # (3, 14, N): x, y, occluded (1) / visible (0)
        arr = np.stack([np.vstack([j.T, (~vis).astype(float)]) for j, vis in people], -1)
        names = [f"im{i + 1:04d}.jpg" for i in range(n)]
    assert arr.shape == ((14, 3, n) if extended else (3, 14, n))
    for name in names:
        make_image(tmp_path / "images" / name, 220, 260)
    scipy.io.savemat(tmp_path / "joints.mat", {"joints": arr})

    ims = load_annotations(tmp_path / "joints.mat")
    assert [im.file_name for im in ims] == names
    for im, (j, _) in zip(ims, people):
        assert (im.width, im.height) == (220, 260)
        assert im.path == tmp_path / "images" / im.file_name
        (p,) = im.people
        assert p.layout == "lsp" and p.names == LSP_JOINTS
        np.testing.assert_allclose(p.joints, j)
        expect = np.full(14, 2)
        expect[LSP_JOINTS.index("left_wrist")] = 1
        np.testing.assert_array_equal(p.visibility, expect)
        x0, y0, w, h = p.bbox  # tight around the labelled joints
        assert (x0, y0, w, h) == pytest.approx((j[:, 0].min(), j[:, 1].min(),
                                                np.ptp(j[:, 0]), np.ptp(j[:, 1])))


def test_lsp_json_list_and_write_lsp_round_trip(tmp_path):
    make_image(tmp_path / "one.jpg")
    make_image(tmp_path / "two.jpg", 300, 200)
    (j1, vis1), (j2, _) = lsp_people(2)
    entries = [
        {"image": "one.jpg", "joints": [[*xy, int(v)] for xy, v in zip(j1.tolist(), vis1)]},
        # a second person in the same image, with an unlabelled head top
        {"image": "one.jpg", "joints": [[*xy, 1] for xy in j2.tolist()[:13]] + [[0, 0, 0]]},
        {"image": "two.jpg", "joints": [[0, 0, 0]] * 14},  # nothing labelled: dropped
    ]
    (tmp_path / "lsp.json").write_text(json.dumps(entries))
    ims = load_annotations(tmp_path / "lsp.json")
    assert [im.file_name for im in ims] == ["one.jpg", "two.jpg"]
    assert (ims[1].width, ims[1].height, ims[1].people) == (300, 200, [])  # size from the image
    a, b = ims[0].people
    np.testing.assert_allclose(a.joints, j1)
    assert a.visibility[LSP_JOINTS.index("left_wrist")] == 1
    assert a.visibility[LSP_JOINTS.index("neck")] == 2
    assert b.visibility[LSP_JOINTS.index("head_top")] == 0
    assert (b.visibility[:13] == 2).all()

    ims[0].people[0].id = 3
    ims[0].people[0].extra = {"source": "test"}
    out = write_lsp(tmp_path / "w" / "lsp_out.json", ims)
    raw = json.loads(out.read_text())
    assert raw["layout"] == "lsp" and raw["joints"] == list(LSP_JOINTS)
    assert len(raw["images"][0]["people"]) == 2 and len(raw["images"][0]["people"][0]["joints"]) == 14
    back = load_annotations(out, images=tmp_path)
    assert [im.file_name for im in back] == ["one.jpg", "two.jpg"]
    for p0, p1 in zip(ims[0].people, back[0].people):
        np.testing.assert_allclose(p0.joints, p1.joints)
        np.testing.assert_array_equal(p0.visibility, p1.visibility)
        assert p0.bbox == pytest.approx(p1.bbox)
        assert (p0.id, p0.extra) == (p1.id, p1.extra)
    assert back[1].people == []


def test_lsp_dict_single_person_entries(tmp_path):
    make_image(tmp_path / "one.jpg")
    j, vis = lsp_people(1)[0]
    (tmp_path / "d.json").write_text(json.dumps({"layout": "lsp", "images": [
        {"image": "one.jpg", "joints": [[*xy, int(v)] for xy, v in zip(j.tolist(), vis)]}]}))
    (p,) = load_annotations(tmp_path / "d.json")[0].people
    np.testing.assert_allclose(p.joints, j)


# --------------------------------------------------------------------------- mapping and conversion


def test_fitter_keypoints_mapping():
    from vizcraft.body.model import KEYPOINTS

    j, v = standing("lsp")
    v[LSP_JOINTS.index("left_elbow")] = 1
    v[LSP_JOINTS.index("right_knee")] = 0
    kp, conf = PersonAnnotation(j, v, "lsp").fitter_keypoints()
    assert kp.shape == (23, 2) and conf.shape == (23,) and len(KEYPOINTS) == 23
    np.testing.assert_array_equal(kp[KEYPOINTS.index("right_wrist")], j[LSP_JOINTS.index("right_wrist")])
    np.testing.assert_array_equal(kp[KEYPOINTS.index("left_hip")], j[LSP_JOINTS.index("left_hip")])
    assert conf[KEYPOINTS.index("right_wrist")] == 1.0
    assert conf[KEYPOINTS.index("left_elbow")] == 0.5
    assert conf[KEYPOINTS.index("right_knee")] == 0.0
    # face and foot points do not exist in LSP; neck / head top have no fitter keypoint
    assert conf[KEYPOINTS.index("nose")] == 0 and conf[KEYPOINTS.index("left_heel")] == 0
    assert conf.sum() == pytest.approx(10 * 1.0 + 0.5)  # 12 limb joints: 10 visible, 1 occluded
    head = j[LSP_JOINTS.index("head_top")]
    assert not (kp == head).all(1).any()

    jc, vc = standing("coco")
    kp, conf = PersonAnnotation(jc, vc, "coco").fitter_keypoints()
    np.testing.assert_array_equal(kp[:17], jc)
    assert (conf[:17] == 1).all() and (conf[17:] == 0).all()


def test_convert_coco_lsp_coco():
    j, v = standing("coco")
    v[COCO_JOINTS.index("left_knee")] = 1
    v[COCO_JOINTS.index("right_ankle")] = 0
    p = PersonAnnotation(j, v, "coco", bbox=(40, 10, 120, 250), id=4, extra={"k": [1]})
    lsp = convert(p, "lsp")
    assert lsp.layout == "lsp" and lsp.bbox == p.bbox and lsp.id == 4 and lsp.extra == {"k": [1]}
    np.testing.assert_array_equal(lsp.joints[LSP_JOINTS.index("neck")], [100, 70])  # shoulders' midpoint
    assert lsp.visibility[LSP_JOINTS.index("neck")] == 2
    assert lsp.visibility[LSP_JOINTS.index("head_top")] == 0
    np.testing.assert_array_equal(lsp.joints[LSP_JOINTS.index("head_top")], [0, 0])
    back = convert(lsp, "coco")
    limbs = [i for i, n in enumerate(COCO_JOINTS) if n in LSP_JOINTS]
    assert len(limbs) == 12
    np.testing.assert_array_equal(back.joints[limbs], p.joints[limbs])
    np.testing.assert_array_equal(back.visibility[limbs], p.visibility[limbs])
    assert (back.visibility[:5] == 0).all()  # face points are not derivable from LSP
    same = convert(p, "coco")
    assert same is not p and same.joints is not p.joints
    np.testing.assert_array_equal(same.joints, p.joints)
    # one shoulder missing: no neck
    v2 = v.copy()
    v2[COCO_JOINTS.index("left_shoulder")] = 0
    assert convert(PersonAnnotation(j, v2, "coco"), "lsp").visibility[LSP_JOINTS.index("neck")] == 0


def test_with_joints_and_height():
    j, v = standing("coco")
    tight = (60.0, 36.0, 80.0, 204.0)
    p = PersonAnnotation(j, v, "coco", bbox=(50.0, 16.0, 100.0, 244.0))  # margins 10/20/10/20
    assert PersonAnnotation(j, v, "coco").bbox == tight
    moved = p.with_joints(j + [30, 5])
    assert moved.bbox == pytest.approx((80.0, 21.0, 100.0, 244.0))
    assert p.bbox == (50.0, 16.0, 100.0, 244.0)  # the original is unchanged
    assert p.height_px() == pytest.approx(244.0)  # the bbox is taller than 204 * 1.15 = 234.6
    assert PersonAnnotation(j, v, "coco", bbox=(0, 0, 10, 10)).height_px() == pytest.approx(204 * 1.15)


# --------------------------------------------------------------------------- skip reasons


def test_skip_reason():
    j, v = standing("coco")
    assert skip_reason(PersonAnnotation(j, v, "coco"), 200, 300) is None
    out = j.copy()
    out[COCO_JOINTS.index("right_wrist")] = [-30, 150]
    r = skip_reason(PersonAnnotation(out, v, "coco"), 200, 300)
    assert r.startswith("joint right_wrist outside the image") and "x=-30" in r
    edge = j.copy()
    edge[COCO_JOINTS.index("right_wrist")] = [200.4, 150]  # within the 1 px tolerance
    assert skip_reason(PersonAnnotation(edge, v, "coco"), 200, 300) is None
    edge[COCO_JOINTS.index("right_wrist")] = [201.5, 150]
    assert "outside the image" in skip_reason(PersonAnnotation(edge, v, "coco"), 200, 300)
    small = PersonAnnotation(j * 0.2, v, "coco")
    assert skip_reason(small, 200, 300) == "too small: 47 px tall (need 64)"
    assert skip_reason(small, 200, 300, min_height_px=40) is None
    few = v.copy()
    few[:] = 0
    few[[0, 5, 6, 11, 12]] = 2  # nose, shoulders, hips
    assert skip_reason(PersonAnnotation(j, few, "coco"), 200, 300) == "only 5 labelled joints (need 6)"
    nohips = v.copy()
    nohips[[11, 12]] = 0
    assert skip_reason(PersonAnnotation(j, nohips, "coco"), 200, 300) == "hips not labelled"


# --------------------------------------------------------------------------- errors


def test_missing_image_file(tmp_path):
    path = coco_file(tmp_path)
    (tmp_path / "a.jpg").unlink()
    with pytest.raises(AnnotationError) as e:
        load_annotations(path)
    assert str(path) in str(e.value) and "a.jpg" in str(e.value) and "not found" in str(e.value)


def test_malformed_keypoints(tmp_path):
    path = coco_file(tmp_path)
    data = json.loads(path.read_text())
    data["annotations"][1]["keypoints"] = data["annotations"][1]["keypoints"][:-1]
    path.write_text(json.dumps(data))
    with pytest.raises(AnnotationError) as e:
        load_annotations(path)
    msg = str(e.value)
    assert str(path) in msg and "a.jpg" in msg and "annotation 1" in msg and "51 values" in msg

    data["annotations"][1]["keypoints"] = ["x"] * 51
    path.write_text(json.dumps(data))
    with pytest.raises(AnnotationError, match="not a number"):
        load_annotations(path)

    make_image(tmp_path / "one.jpg")
    (tmp_path / "lsp.json").write_text(json.dumps([{"image": "one.jpg", "joints": [[1, 2, 1]] * 13}]))
    with pytest.raises(AnnotationError) as e:
        load_annotations(tmp_path / "lsp.json")
    assert "lsp.json" in str(e.value) and "one.jpg" in str(e.value) and "14 joints" in str(e.value)


def test_unknown_keypoint_names(tmp_path):
    path = coco_file(tmp_path)
    data = json.loads(path.read_text())
    data["categories"][0]["keypoints"] = [f"kp{i}" for i in range(17)]
    path.write_text(json.dumps(data))
    with pytest.raises(AnnotationError) as e:
        load_annotations(path)
    assert str(path) in str(e.value) and "kp16" in str(e.value) and "person" in str(e.value)


def test_bad_mat_shape(tmp_path):
    scipy.io.savemat(tmp_path / "joints.mat", {"joints": np.zeros((2, 14, 3))})
    with pytest.raises(AnnotationError, match=r"\(2, 14, 3\)"):
        load_annotations(tmp_path / "joints.mat")


# --------------------------------------------------------------------------- atomic writes


def _leftovers(folder: Path, name: str):
    return [p.name for p in folder.iterdir() if p.name != name]


@pytest.mark.parametrize("writer", [write_coco, write_lsp])
def test_writes_are_atomic(tmp_path, monkeypatch, writer):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    target = out_dir / "ann.json"
    target.write_text("OLD CONTENT")
    make_image(tmp_path / "a.jpg")
    j, v = standing("coco")
    # an un-serialisable extra fails half way through writing the temporary file
    im = ImageAnnotations("a.jpg", tmp_path / "a.jpg", 200, 300,
                          [PersonAnnotation(j, v, "coco", extra={"bad": object()})])
    with pytest.raises(AnnotationError, match="ann.json"):
        writer(target, [im])
    assert target.read_text() == "OLD CONTENT"
    assert _leftovers(out_dir, "ann.json") == []

    # a failure at the final rename leaves the old file too
    im.people[0].extra = {}

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        writer(target, [im])
    monkeypatch.undo()
    assert target.read_text() == "OLD CONTENT"
    assert _leftovers(out_dir, "ann.json") == []

    writer(target, [im])  # and a good write replaces it
    assert load_annotations(target, images=tmp_path)[0].people[0].layout in ("coco", "lsp")
    assert _leftovers(out_dir, "ann.json") == []


# --------------------------------------------------------------------------- real data


@pytest.mark.shared
@pytest.mark.skipif(not REAL_COCO.is_file(), reason=f"shared COCO test file not found at {REAL_COCO}")
def test_real_coco_test_file():
    ims = load_annotations(REAL_COCO)
    assert len(ims) == 4
    for im in ims:
        assert im.people, im.file_name
        with Image.open(im.path) as img:
            assert (im.width, im.height) == img.size
        for p in im.people:
            assert p.layout == "coco" and (p.visibility > 0).any()
            assert "segmentation" in p.extra
    # the two annotations with no labelled keypoints are dropped (14 in the file)
    assert sum(len(im.people) for im in ims) == 12
    # every remaining person is usable (the smallest is 96 px tall, all joints inside)
    assert [skip_reason(p, im.width, im.height) for im in ims for p in im.people] == [None] * 12


def test_a_coco_segmentation_decodes_from_polygons_and_run_lengths():
    truth = np.zeros((40, 60), bool)
    truth[10:30, 20:45] = True
    rle = coco_mask.encode(np.asfortranarray(truth.astype(np.uint8)))
    compressed = {"size": rle["size"], "counts": rle["counts"].decode()}
    # uncompressed counts: alternating runs in column-major order, starting with zeros
    flat = truth.T.reshape(-1)
    edges = np.flatnonzero(np.diff(flat.astype(int))) + 1
    runs = np.diff(np.r_[0, edges, flat.size]).tolist()
    uncompressed = {"size": [40, 60], "counts": runs}
    polygon = [[20, 10, 45, 10, 45, 30, 20, 30]]
    for seg in (compressed, uncompressed):
        assert np.array_equal(segmentation_mask(seg, 60, 40), truth)
    assert np.abs(segmentation_mask(polygon, 60, 40).astype(int) - truth).sum() <= 45 + 20   # a rim, at most
    assert segmentation_mask([], 60, 40) is None and segmentation_mask(None, 60, 40) is None
    with pytest.raises(AnnotationError, match=r"img.jpg person 0: segmentation size \[40, 60\]"):
        segmentation_mask(compressed, 80, 40, "img.jpg person 0")
    with pytest.raises(AnnotationError, match="img.jpg person 0: cannot read its segmentation"):
        segmentation_mask({"size": [40, 60], "counts": "!!!garbage"}, 60, 40, "img.jpg person 0")
    with pytest.raises(AnnotationError, match="img.jpg person 0: cannot read its segmentation"):
        segmentation_mask([["x", 1, 2, 3, 4, 5]], 60, 40, "img.jpg person 0")
