"""COCO keypoints JSON for ``vizcraft augment``: whole annotated sets read (strictly: every
malformed entry is an error naming the file, image and annotation) and written.

The file holds ``images`` / ``annotations`` / ``categories``; each annotation has
``keypoints = [x, y, v] * J`` in the order of its category's keypoint names, which must be
the 17 COCO joints (layout ``"coco"``) or the 14 LSP joints (``"lsp"``, as mmpose writes LSP
sets). The joint names are the body's, :data:`vizcraft.body.coco.COCO_JOINTS`; the body's
own one-person reader is :func:`vizcraft.body.detect.keypoints_from_coco`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as coco_mask

from .annotation_io import (ImageFinder, bbox_of, dump, entry_errors, entry_size, fmt, int_or_none,
                            next_ids, triplets)
from .annotation_model import (COCO_JOINTS, AnnotationError, ImageAnnotations, PersonAnnotation,
                               convert, layout_of)

__all__ = ["COCO_SKELETON", "is_coco", "read_coco", "write_coco", "segmentation_mask", "mask_segmentation"]

# The COCO person skeleton (1-based joint indices, as in the COCO keypoints files).
COCO_SKELETON: tuple[tuple[int, int], ...] = (
    (16, 14), (14, 12), (17, 15), (15, 13), (12, 13), (6, 12), (7, 13), (6, 7), (6, 8), (7, 9),
    (8, 10), (9, 11), (2, 3), (1, 2), (1, 3), (2, 4), (3, 5), (4, 6), (5, 7),
)
# Annotation fields the COCO writer computes itself; everything else is passed through.
_COCO_OWN = frozenset({"id", "image_id", "category_id", "keypoints", "num_keypoints", "bbox",
                       "area", "iscrowd"})


def segmentation_mask(segmentation, width: int, height: int, where: str = "annotation") -> np.ndarray | None:
    """(H, W) bool: a COCO ``segmentation`` - polygons ``[[x, y, x, y, ...], ...]`` or a
    run-length encoding ``{"size": [H, W], "counts": ...}`` (compressed string or list) -
    decoded with pycocotools; None when there is none (or only polygons of fewer than three
    points). AnnotationError naming ``where`` when it is malformed or its size is not the
    image's."""
    if not segmentation:
        return None
    try:
        if isinstance(segmentation, dict):
            size = [int(v) for v in segmentation.get("size", ())]
            if size != [height, width]:
                raise AnnotationError(f"{where}: segmentation size {size} is not the image's [{height}, {width}]")
            rle = segmentation
            if isinstance(rle.get("counts"), list):
                rle = coco_mask.frPyObjects(rle, height, width)
            m = coco_mask.decode(rle)
        else:
            # a polygon of fewer than three points outlines nothing (real sets have some)
            polys = [[float(v) for v in p] for p in segmentation]
            polys = [p for p in polys if len(p) >= 6]
            if not polys:
                return None
            m = coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(polys, height, width)))
    except AnnotationError:
        raise
    except (TypeError, ValueError, KeyError) as e:
        raise AnnotationError(f"{where}: cannot read its segmentation ({e})") from e
    return np.asarray(m, bool).reshape(height, width)


def mask_segmentation(mask: np.ndarray) -> dict:
    """A COCO run-length ``segmentation`` (``{"size": [H, W], "counts": str}``) of ``mask``
    (H, W) bool, as :func:`segmentation_mask` reads it."""
    rle = coco_mask.encode(np.asfortranarray(np.asarray(mask, np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def is_coco(data) -> bool:
    """Whether parsed JSON is a COCO file (a dict with ``annotations``)."""
    return isinstance(data, dict) and "annotations" in data


def read_coco(path: Path, data: dict, finder: ImageFinder) -> list[ImageAnnotations]:
    """The images of parsed COCO keypoints JSON ``data`` (read from ``path``), in file order.
    Annotations of categories without keypoint names are passed over."""
    cats = data.get("categories") or []
    layouts: dict[Any, tuple[str, np.ndarray]] = {}
    for c in cats:
        if isinstance(c, dict) and c.get("keypoints"):
            label = c.get("name", c.get("id"))
            layouts[c.get("id")] = layout_of(c["keypoints"], f"{path}: category {label!r}")
    if not layouts:
        raise AnnotationError(f"{path}: no category lists keypoint names (not a COCO keypoints file)")
    single = next(iter(layouts.values())) if len(layouts) == 1 else None

    raw_images = data.get("images")
    if not isinstance(raw_images, list):
        raise AnnotationError(f"{path}: 'images' must be a list")
    out: list[ImageAnnotations] = []
    by_id: dict[Any, ImageAnnotations] = {}
    for k, im in enumerate(raw_images):
        if not isinstance(im, dict) or not isinstance(im.get("file_name"), str):
            raise AnnotationError(f"{path}: image entry {k} has no file_name")
        where = f"image {im['file_name']!r}"
        with entry_errors(path, where):
            im_id = int_or_none(im.get("id"), "id")
        name, p = finder.find(im["file_name"])
        w, h = entry_size(im, p, path, where)
        rec = ImageAnnotations(name, p, w, h, [], im_id)
        if im_id in by_id:
            raise AnnotationError(f"{path}: {where}: image id {im_id} is used twice")
        by_id[im_id] = rec
        out.append(rec)

    anns = data.get("annotations")
    if not isinstance(anns, list):
        raise AnnotationError(f"{path}: 'annotations' must be a list")
    for k, a in enumerate(anns):
        if not isinstance(a, dict):
            raise AnnotationError(f"{path}: annotation {k} is not an object")
        rec = by_id.get(a.get("image_id"))
        if rec is None:
            raise AnnotationError(f"{path}: annotation {k} (id {a.get('id')}) refers to image id "
                                  f"{a.get('image_id')!r}, which is not in 'images'")
        where = f"image {rec.file_name!r}, annotation {k} (id {a.get('id')})"
        if "category_id" in a and a["category_id"] in layouts:
            layout, order = layouts[a["category_id"]]
        elif single is not None and "category_id" not in a:
            layout, order = single
        elif "keypoints" not in a:
            continue  # a non-keypoint category (e.g. a full COCO instances file)
        else:
            raise AnnotationError(f"{path}: {where}: category {a.get('category_id')!r} has no "
                                  "keypoint names")
        with entry_errors(path, where):
            kp = triplets(a.get("keypoints"), len(order), "keypoints")[order]
            v = kp[:, 2]
            if not np.isin(v, (0, 1, 2)).all():
                raise ValueError(f"keypoint visibility must be 0, 1 or 2, got "
                                 f"{sorted(set(v.tolist()) - {0.0, 1.0, 2.0})}")
            bbox = bbox_of(a, "annotation")
            ann_id = int_or_none(a.get("id"), "id")
        if not (v > 0).any():
            continue
        extra = {key: val for key, val in a.items() if key not in _COCO_OWN}
        rec.people.append(PersonAnnotation(kp[:, :2], v.astype(int), layout, bbox, ann_id, extra))
    return out


def write_coco(path, images: list[ImageAnnotations]) -> Path:
    """Write COCO keypoints JSON, atomically.

    Parameters
    ----------
    path : str or Path
        Output file; parent folders are created. An existing file is replaced only once the
        new one is completely written.
    images : list of ImageAnnotations
        Every person is converted to the ``"coco"`` layout. Missing image and annotation
        ids are assigned (after the largest used one). Each annotation gets
        ``keypoints`` (``[x, y, v] * 17``, unlabelled joints ``0, 0, 0``), ``num_keypoints``,
        ``bbox`` (x, y, w, h pixels), ``area`` (bbox area, px²), ``iscrowd`` 0 and
        ``category_id`` 1, then the person's ``extra`` fields.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    AnnotationError
        An extra field cannot be written as JSON (the old file is left as it was).
    """
    image_ids = next_ids(im.id for im in images)
    ann_ids = next_ids(p.id for im in images for p in im.people)
    out_images, out_anns = [], []
    for im in images:
        im_id = im.id if im.id is not None else next(image_ids)
        out_images.append({"id": im_id, "file_name": im.file_name, "width": int(im.width),
                           "height": int(im.height)})
        for person in im.people:
            p = convert(person, "coco")
            kp = [c for (x, y), v in zip(p.joints, p.visibility)
                  for c in ((fmt(x), fmt(y), int(v)) if v > 0 else (0, 0, 0))]
            bbox = [float(b) for b in p.bbox] if p.bbox is not None else [0.0, 0.0, 0.0, 0.0]
            rec = {"id": p.id if p.id is not None else next(ann_ids), "image_id": im_id,
                   "category_id": 1, "keypoints": kp,
                   "num_keypoints": int((p.visibility > 0).sum()), "bbox": bbox,
                   "area": bbox[2] * bbox[3], "iscrowd": 0}
            rec.update({k: v for k, v in p.extra.items() if k not in _COCO_OWN})
            out_anns.append(rec)
    payload = {
        "images": out_images,
        "annotations": out_anns,
        "categories": [{"id": 1, "name": "person", "supercategory": "person",
                        "keypoints": list(COCO_JOINTS),
                        "skeleton": [list(s) for s in COCO_SKELETON]}],
    }
    return dump(path, payload)
