"""LSP (Leeds Sports Pose) annotations for ``vizcraft augment``: the original ``joints.mat``
files, the LSP JSON list and the dict form :func:`write_lsp` writes (14 joints,
:data:`~.annotation_model.LSP_JOINTS`; see :mod:`.annotation_model` for the flags)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .annotation_io import (ImageFinder, bbox_of, dump, entry_errors, entry_size, fmt, image_size,
                            int_or_none, triplets)
from .annotation_model import (LSP_JOINTS, AnnotationError, ImageAnnotations, PersonAnnotation,
                               convert, norm_name)

__all__ = ["LSP_SKELETON", "is_lsp_dict", "is_lsp_list", "read_lsp_dict", "read_lsp_list",
           "read_lsp_mat", "write_lsp"]

# The LSP skeleton (1-based, LSP order): legs, arms, shoulders to neck, neck to head top.
LSP_SKELETON: tuple[tuple[int, int], ...] = (
    (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (7, 8), (8, 9), (10, 11), (11, 12), (9, 13),
    (10, 13), (13, 14), (3, 9), (4, 10),
)
# Person fields the LSP dict form holds itself.
_LSP_OWN = frozenset({"joints", "id", "bbox"})


def _flags_to_visibility(xy: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """``(N, 2)`` LSP coordinates and ``(N,)`` bool visible flags -> ``(N,)`` COCO visibility."""
    vis = np.where(visible, 2, 1)
    unlabelled = ~np.isfinite(xy).all(1) | (xy == 0).all(1)
    vis[unlabelled] = 0
    return vis


# --------------------------------------------------------------------------- reading


def is_lsp_list(data) -> bool:
    """Whether parsed JSON is an LSP JSON list (of ``{"image", "joints"}`` entries)."""
    return isinstance(data, list)


def is_lsp_dict(data) -> bool:
    """Whether parsed JSON is the LSP dict form (a dict with ``layout``)."""
    return isinstance(data, dict) and "layout" in data


def read_lsp_dict(path: Path, data: dict, finder: ImageFinder) -> list[ImageAnnotations]:
    """The images of the dict form ``{"layout": "lsp", "joints": [...], "images": [...]}``."""
    if str(data["layout"]).lower() != "lsp":
        raise AnnotationError(f"{path}: unknown layout {data['layout']!r} (expected 'lsp')")
    names = data.get("joints")
    if names is not None and (not isinstance(names, list)
                              or [norm_name(n) for n in names] != list(LSP_JOINTS)):
        raise AnnotationError(f"{path}: joint names {names} are not the LSP joints in order "
                              f"{list(LSP_JOINTS)}")
    images_list = data.get("images")
    if not isinstance(images_list, list):
        raise AnnotationError(f"{path}: 'images' must be a list")
    return read_lsp_list(path, images_list, finder)


def read_lsp_list(path: Path, entries: list, finder: ImageFinder) -> list[ImageAnnotations]:
    """The images of LSP JSON entries ``{"image", "joints"}`` or ``{"image", "people": [{"joints"}]}``
    (entries naming the same image add to it)."""
    out: list[ImageAnnotations] = []
    by_name: dict[str, ImageAnnotations] = {}
    for k, e in enumerate(entries):
        if not isinstance(e, dict) or not isinstance(e.get("image"), str):
            raise AnnotationError(f"{path}: entry {k} has no 'image' file name")
        where = f"image {e['image']!r} (entry {k})"
        rec = by_name.get(e["image"])
        if rec is None:
            name, p = finder.find(e["image"])
            w, h = entry_size(e, p, path, where)
            with entry_errors(path, where):
                im_id = int_or_none(e.get("id"), "id")
            rec = ImageAnnotations(name, p, w, h, [], im_id)
            by_name[e["image"]] = rec
            out.append(rec)
        if "people" in e:
            people = e["people"]
            if not isinstance(people, list):
                raise AnnotationError(f"{path}: {where}: 'people' must be a list")
            labels = [f"person {i}" for i in range(len(people))]
        elif "joints" in e:
            people, labels = [e], ["joints"]
        else:
            continue
        for person, label in zip(people, labels):
            with entry_errors(path, f"{where}, {label}"):
                if not isinstance(person, dict):
                    raise ValueError("must be an object with 'joints'")
                j = triplets(person.get("joints"), len(LSP_JOINTS), "joints")
                if not np.isin(j[:, 2], (0, 1, 2)).all():
                    raise ValueError("joint flags must be 1 (visible) or 0 (not visible)")
                bbox = bbox_of(person, "person")
                pid = int_or_none(person.get("id"), "id") if person is not e else None
            vis = _flags_to_visibility(j[:, :2], j[:, 2] > 0)
            if not (vis > 0).any():
                continue
            skip = _LSP_OWN | ({"image", "width", "height", "people", "id"} if person is e else set())
            extra = {key: val for key, val in person.items() if key not in skip}
            rec.people.append(PersonAnnotation(j[:, :2], vis, "lsp", bbox, pid, extra))
    return out


def read_lsp_mat(path: Path, finder: ImageFinder) -> list[ImageAnnotations]:
    """The images of an LSP ``joints.mat``: ``(3, 14, N)`` (LSP, images ``im0001.jpg``) or
    ``(14, 3, N)`` (LSP-extended, ``im00001.jpg``); one person or none per image."""
    # scipy.io takes 0.18 s to import, more than the rest of the annotation readers together
    # (0.15 s), and only .mat files need it
    import scipy.io

    try:
        mat = scipy.io.loadmat(str(path))
    except FileNotFoundError:
        raise AnnotationError(f"{path}: annotation file not found") from None
    except Exception as exc:  # noqa: BLE001 - scipy raises several types for bad files
        raise AnnotationError(f"{path}: cannot read as a MATLAB file ({exc})") from None
    if "joints" not in mat:
        keys = [k for k in mat if not k.startswith("__")]
        raise AnnotationError(f"{path}: no 'joints' matrix (has {keys})")
    j = np.asarray(mat["joints"], dtype=float)
    if j.ndim == 2:
        j = j[..., None]
    if j.ndim == 3 and j.shape[:2] == (3, 14):  # LSP: rows x, y, occluded
        xyv = j.transpose(2, 1, 0)
        visible = xyv[:, :, 2] == 0
        patterns = ("im%04d.jpg", "im%05d.jpg")
    elif j.ndim == 3 and j.shape[:2] == (14, 3):  # LSP-extended: columns x, y, visible
        xyv = j.transpose(2, 0, 1)
        visible = xyv[:, :, 2] > 0
        patterns = ("im%05d.jpg", "im%04d.jpg")
    else:
        raise AnnotationError(f"{path}: 'joints' has shape {j.shape}; expected (3, 14, N) (LSP) "
                              "or (14, 3, N) (LSP-extended)")
    out = []
    for i in range(xyv.shape[0]):
        names = [p % (i + 1) for p in patterns]
        name, p = finder.find(names[0], names[1])
        w, h = image_size(p, path)
        vis = _flags_to_visibility(xyv[i, :, :2], visible[i])
        xy = np.where(vis[:, None] > 0, xyv[i, :, :2], 0.0)
        people = [PersonAnnotation(xy, vis, "lsp")] if (vis > 0).any() else []
        out.append(ImageAnnotations(name, p, w, h, people, None))
    return out


# --------------------------------------------------------------------------- writing


def write_lsp(path, images: list[ImageAnnotations]) -> Path:
    """Write the LSP JSON dict form, atomically.

    The file is ``{"layout": "lsp", "joints": LSP_JOINTS, "images": [{"image", "width",
    "height", "people": [{"joints": [[x, y, v] * 14], ...}]}]}`` (pixels; v 1 visible, 0 not
    visible; unlabelled joints ``[0, 0, 0]``). Each person also keeps its ``id`` and
    ``bbox`` when set, and its ``extra`` fields; an image keeps its ``id`` when set.
    Every person is converted to the ``"lsp"`` layout first.

    Parameters
    ----------
    path : str or Path
        Output file; an existing file is replaced only once the new one is complete.
    images : list of ImageAnnotations

    Returns
    -------
    Path
        ``path``.
    """
    out = []
    for im in images:
        people = []
        for person in im.people:
            p = convert(person, "lsp")
            joints = [[fmt(x), fmt(y), 1 if v == 2 else 0] if v > 0 else [0, 0, 0]
                      for (x, y), v in zip(p.joints, p.visibility)]
            rec: dict[str, Any] = {"joints": joints}
            if p.id is not None:
                rec["id"] = p.id
            if p.bbox is not None:
                rec["bbox"] = [float(b) for b in p.bbox]
            rec.update({k: v for k, v in p.extra.items() if k not in _LSP_OWN})
            people.append(rec)
        entry: dict[str, Any] = {"image": im.file_name, "width": int(im.width),
                                 "height": int(im.height)}
        if im.id is not None:
            entry["id"] = im.id
        entry["people"] = people
        out.append(entry)
    return dump(path, {"layout": "lsp", "joints": list(LSP_JOINTS), "images": out})
