"""2D pose annotations for ``vizcraft augment``: read, check, convert and write them.

Two joint layouts are understood, both in image pixels (x to the right, y down):

``"coco"`` (17 joints, :data:`COCO_JOINTS`)
    The COCO keypoints layout: nose, eyes, ears, shoulders, elbows, wrists, hips, knees,
    ankles. Read from and written to COCO keypoints JSON (``images`` / ``annotations`` /
    ``categories``; each annotation holds ``keypoints = [x, y, v] * 17``).

``"lsp"`` (14 joints, :data:`LSP_JOINTS`)
    The Leeds Sports Pose / Image-Parsing layout: right leg (ankle, knee, hip), left leg
    (hip, knee, ankle), right arm (wrist, elbow, shoulder), left arm (shoulder, elbow,
    wrist), neck, head top. Read from the original ``joints.mat`` (LSP: ``(3, 14, N)``;
    LSP-extended: ``(14, 3, N)``, images ``im0001.jpg`` / ``im00001.jpg``), from an LSP JSON
    list ``[{"image", "joints": [[x, y, v] * 14]}]``, from the dict form
    ``{"layout": "lsp", "joints": [...], "images": [...]}`` that :func:`write_lsp` writes,
    and from COCO-style JSON whose category keypoint names are the 14 LSP names.

Visibility is held per joint in the COCO convention: 0 not labelled, 1 labelled but not
visible (occluded), 2 labelled and visible. LSP flags are mapped as visible -> 2 and not
visible -> 1; a joint at (0, 0) or with non-finite coordinates counts as not labelled (0).
The flag in the original LSP ``(3, 14, N)`` ``joints.mat`` is an *occlusion* flag despite the
dataset's README (0 = visible, 1 = occluded); the LSP-extended ``(14, 3, N)`` file and the
LSP JSON forms use 1 = visible, 0 = not visible. Unlabelled joints are held at (0, 0).

The body fitter works in its own keypoint order, :data:`vizcraft.body.model.KEYPOINTS`
(the 17 COCO names then six foot points); :meth:`PersonAnnotation.fitter_keypoints` maps
either layout onto it. The LSP neck and head top have no fitter keypoint: they are carried
through for output only.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import atomic_path

__all__ = [
    "COCO_JOINTS",
    "COCO_SKELETON",
    "LSP_JOINTS",
    "MIN_LABELLED_JOINTS",
    "AnnotationError",
    "ImageAnnotations",
    "PersonAnnotation",
    "convert",
    "load_annotations",
    "skip_reason",
    "write_coco",
    "write_lsp",
]

COCO_JOINTS: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
LSP_JOINTS: tuple[str, ...] = (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "right_wrist", "right_elbow", "right_shoulder", "left_shoulder", "left_elbow", "left_wrist",
    "neck", "head_top",
)
# The COCO person skeleton (1-based joint indices, as in the COCO keypoints files).
COCO_SKELETON: tuple[tuple[int, int], ...] = (
    (16, 14), (14, 12), (17, 15), (15, 13), (12, 13), (6, 12), (7, 13), (6, 7), (6, 8), (7, 9),
    (8, 10), (9, 11), (2, 3), (1, 2), (1, 3), (2, 4), (3, 5), (4, 6), (5, 7),
)
# The LSP skeleton (1-based, LSP order): legs, arms, shoulders to neck, neck to head top.
LSP_SKELETON: tuple[tuple[int, int], ...] = (
    (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (7, 8), (8, 9), (10, 11), (11, 12), (9, 13),
    (10, 13), (13, 14), (3, 9), (4, 10),
)
# A person needs at least this many labelled joints to be worked with (see skip_reason).
MIN_LABELLED_JOINTS = 6

_LAYOUTS = {"coco": COCO_JOINTS, "lsp": LSP_JOINTS}
# Fitter confidence for visibility 0 / 1 / 2.
_CONFIDENCE = np.array([0.0, 0.5, 1.0])
# Annotation fields the COCO writer computes itself; everything else is passed through.
_COCO_OWN = frozenset({"id", "image_id", "category_id", "keypoints", "num_keypoints", "bbox",
                       "area", "iscrowd"})
# Person fields the LSP dict form holds itself.
_LSP_OWN = frozenset({"joints", "id", "bbox"})
_NAME_ALIASES = {"head": "head_top", "headtop": "head_top", "top_of_head": "head_top",
                 "head_top_": "head_top"}


class AnnotationError(ValueError):
    """An annotation file cannot be read or written; the message names the file, the image or
    person concerned, and the reason."""


# --------------------------------------------------------------------------- data classes


@dataclass(eq=False)  # equality is identity: the fields hold numpy arrays
class PersonAnnotation:
    """One annotated person.

    Attributes
    ----------
    joints : numpy.ndarray
        ``(J, 2)`` float, pixels (x right, y down), in the order of :attr:`names`
        (J = 17 for ``"coco"``, 14 for ``"lsp"``). Unlabelled joints are (0, 0).
    visibility : numpy.ndarray
        ``(J,)`` int: 0 not labelled, 1 labelled but not visible, 2 visible.
    layout : str
        ``"coco"`` or ``"lsp"``.
    bbox : tuple of 4 float or None
        ``(x, y, w, h)`` in pixels. When absent it is computed from the labelled joints
        (their tight extent); None only when no joint is labelled.
    id : int or None
        The annotation id in the input file, if any.
    extra : dict
        Other fields of the input annotation (e.g. COCO ``segmentation``), passed through
        on write.
    """

    joints: np.ndarray
    visibility: np.ndarray
    layout: str
    bbox: tuple[float, float, float, float] | None = None
    id: int | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.layout not in _LAYOUTS:
            raise ValueError(f"unknown joint layout {self.layout!r} (known: coco, lsp)")
        n = len(_LAYOUTS[self.layout])
        joints = np.array(self.joints, dtype=float)
        vis = np.array(self.visibility, dtype=int)
        if joints.shape != (n, 2) or vis.shape != (n,):
            raise ValueError(f"a {self.layout} person needs ({n}, 2) joints and ({n},) "
                             f"visibility, got {np.shape(self.joints)} and {np.shape(self.visibility)}")
        if vis.min(initial=0) < 0 or vis.max(initial=0) > 2:
            raise ValueError(f"visibility must be 0, 1 or 2, got {sorted(set(vis.tolist()))}")
        joints[vis == 0] = 0.0
        self.joints, self.visibility = joints, vis
        if self.bbox is None:
            self.bbox = _tight_bbox(joints, vis)
        else:
            self.bbox = tuple(float(b) for b in self.bbox)

    @property
    def names(self) -> tuple[str, ...]:
        """The joint names of this person's layout, in the order of :attr:`joints`."""
        return _LAYOUTS[self.layout]

    @property
    def labelled(self) -> np.ndarray:
        """``(J,)`` bool: which joints are labelled (visibility > 0)."""
        return self.visibility > 0

    def joint(self, name: str) -> np.ndarray | None:
        """The ``(2,)`` pixel position of joint ``name``, or None when it is not labelled
        (or not in this layout)."""
        if name not in self.names:
            return None
        i = self.names.index(name)
        return self.joints[i].copy() if self.visibility[i] > 0 else None

    def fitter_keypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """The joints in the body fitter's order, :data:`vizcraft.body.model.KEYPOINTS`.

        Returns
        -------
        keypoints : numpy.ndarray
            ``(23, 2)`` float pixels; (0, 0) where the layout has no such joint.
        confidence : numpy.ndarray
            ``(23,)`` float: 1.0 visible, 0.5 labelled but not visible, 0 otherwise (the
            foot points, and the COCO face points of an LSP person, are always 0). The LSP
            neck and head top have no fitter keypoint and do not appear.
        """
        from ..body.model import KEYPOINTS  # the model module imports torch: only on use

        kp = np.zeros((len(KEYPOINTS), 2))
        conf = np.zeros(len(KEYPOINTS))
        for i, name in enumerate(self.names):
            if name in KEYPOINTS:
                k = KEYPOINTS.index(name)
                kp[k] = self.joints[i]
                conf[k] = _CONFIDENCE[self.visibility[i]]
        return kp, conf

    def with_joints(self, joints, visibility=None) -> PersonAnnotation:
        """A copy with moved joints.

        Parameters
        ----------
        joints : array_like
            ``(J, 2)`` new pixel positions, same layout and order.
        visibility : array_like, optional
            ``(J,)`` new visibility; the old one when omitted.

        Returns
        -------
        PersonAnnotation
            Same layout, id and (copied) extra fields. The bbox is the new labelled joints'
            extent grown on each side by the margin the old bbox had around the old joints
            (margins clipped at 0, so the box always holds the joints).
        """
        vis = self.visibility.copy() if visibility is None else np.asarray(visibility, int)
        new = PersonAnnotation(np.asarray(joints, float).copy(), vis.copy(), self.layout, None,
                               self.id, copy.deepcopy(self.extra))
        old_tight = _tight_bbox(self.joints, self.visibility)
        if new.bbox is not None and self.bbox is not None and old_tight is not None:
            bx, by, bw, bh = self.bbox
            tx, ty, tw, th = old_tight
            left, top = max(tx - bx, 0.0), max(ty - by, 0.0)
            right, bottom = max(bx + bw - tx - tw, 0.0), max(by + bh - ty - th, 0.0)
            nx, ny, nw, nh = new.bbox
            new.bbox = (nx - left, ny - top, nw + left + right, nh + top + bottom)
        return new

    def height_px(self) -> float:
        """Rough person height in pixels.

        The vertical extent of the labelled joints times 1.15 (joints stop short of the
        crown and the soles), and at least the bbox height when a bbox is given. 0 when
        nothing is labelled and there is no bbox.
        """
        lab = self.visibility > 0
        h = 0.0
        if lab.any():
            ys = self.joints[lab, 1]
            h = float(ys.max() - ys.min()) * 1.15
        if self.bbox is not None:
            h = max(h, float(self.bbox[3]))
        return h


@dataclass
class ImageAnnotations:
    """The annotated people of one image.

    Attributes
    ----------
    file_name : str
        The image name as written in the annotation file (a relative path).
    path : pathlib.Path
        The resolved image file.
    width, height : int
        Image size in pixels, from the annotation file or, when absent, read from the image.
    people : list of PersonAnnotation
        May be empty: images without annotated people are kept (the caller decides).
    id : int or None
        The image id in the input file, if any.
    """

    file_name: str
    path: Path
    width: int
    height: int
    people: list[PersonAnnotation]
    id: int | None = None

    def __post_init__(self):
        self.path = Path(self.path)


# --------------------------------------------------------------------------- helpers


def _tight_bbox(joints: np.ndarray, vis: np.ndarray):
    lab = vis > 0
    if not lab.any():
        return None
    lo, hi = joints[lab].min(0), joints[lab].max(0)
    return (float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def _norm_name(name) -> str:
    n = str(name).strip().lower().replace(" ", "_").replace("-", "_")
    return _NAME_ALIASES.get(n, n)


def _layout_of(names, where: str) -> tuple[str, np.ndarray]:
    """Layout of a list of keypoint names, and for each layout joint its index in ``names``."""
    norm = [_norm_name(n) for n in names]
    for layout, ref in _LAYOUTS.items():
        if len(norm) == len(ref) and set(norm) == set(ref):
            return layout, np.array([norm.index(r) for r in ref])
    raise AnnotationError(
        f"{where}: keypoint names {list(names)} are neither the 17 COCO joints "
        f"{list(COCO_JOINTS)} nor the 14 LSP joints {list(LSP_JOINTS)}")


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise AnnotationError(f"{path}: annotation file not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnnotationError(f"{path}: not valid JSON ({exc})") from None


class _ImageFinder:
    """Resolves image file names against the image folder (and its ``images`` subfolder)."""

    def __init__(self, ann_path: Path, images):
        self.ann_path = ann_path
        root = Path(images) if images is not None else ann_path.parent
        self.roots = [root, root / "images"]

    def find(self, file_name: str, *alternatives: str) -> tuple[str, Path]:
        for name in (file_name, *alternatives):
            p = Path(name)
            if p.is_absolute():
                if p.is_file():
                    return name, p
                continue
            for root in self.roots:
                if (root / p).is_file():
                    return name, (root / p).absolute()
        looked = ", ".join(str(r) for r in self.roots)
        raise AnnotationError(f"{self.ann_path}: image {file_name!r} not found "
                              f"(looked in {looked})")


def _image_size(path: Path, ann_path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except Exception as exc:  # noqa: BLE001 - any unreadable image is reported the same way
        raise AnnotationError(f"{ann_path}: cannot read image {path} for its size ({exc})") from None


def _size(entry: dict, path: Path, ann_path: Path, where: str) -> tuple[int, int]:
    w, h = entry.get("width"), entry.get("height")
    if w is None or h is None:
        return _image_size(path, ann_path)
    try:
        w, h = int(w), int(h)
    except (TypeError, ValueError):
        raise AnnotationError(f"{ann_path}: {where}: width/height must be integers, "
                              f"got {entry.get('width')!r} x {entry.get('height')!r}") from None
    if w <= 0 or h <= 0:
        raise AnnotationError(f"{ann_path}: {where}: image size must be positive, got {w} x {h}")
    return w, h


def _triplets(values, n: int, what: str) -> np.ndarray:
    """``values`` as an ``(n, 3)`` float array; flat ``[x, y, v] * n`` or nested ``[[x, y, v]] * n``
    (nested entries may be None for an unlabelled joint). Raises ValueError with a reason."""
    if not isinstance(values, (list, tuple)):
        raise ValueError(f"{what} must be a list, got {type(values).__name__}")
    if values and all(isinstance(v, (list, tuple)) or v is None for v in values):
        if len(values) != n:
            raise ValueError(f"{what} must have {n} joints, got {len(values)}")
        rows = []
        for j, v in enumerate(values):
            if v is None:
                rows.append([0.0, 0.0, 0.0])
                continue
            if len(v) != 3:
                raise ValueError(f"{what}: joint {j} must be [x, y, v], got {len(v)} values")
            rows.append(list(v))
        values = [x for r in rows for x in r]
    elif len(values) != 3 * n:
        raise ValueError(f"{what} must have {3 * n} values ({n} joints x 3), got {len(values)}")
    out = np.empty(3 * n)
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{what}: value {i} is not a number ({v!r})")
        if not math.isfinite(v):
            raise ValueError(f"{what}: value {i} is not finite ({v!r})")
        out[i] = v
    return out.reshape(n, 3)


def _bbox_of(entry: dict, what: str):
    b = entry.get("bbox")
    if b is None:
        return None
    if (not isinstance(b, (list, tuple)) or len(b) != 4
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in b)):
        raise ValueError(f"{what}: bbox must be [x, y, w, h], got {b!r}")
    return tuple(float(v) for v in b)


def _lsp_flags_to_visibility(xy: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """``(N, 2)`` LSP coordinates and ``(N,)`` bool visible flags -> ``(N,)`` COCO visibility."""
    vis = np.where(visible, 2, 1)
    unlabelled = ~np.isfinite(xy).all(1) | (xy == 0).all(1)
    vis[unlabelled] = 0
    return vis


def _int_or_none(v, what: str):
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(v)


# --------------------------------------------------------------------------- loading


def load_annotations(path, images: str | Path | None = None) -> list[ImageAnnotations]:
    """Read a pose annotation file; the format is detected.

    Parameters
    ----------
    path : str or Path
        ``*.mat`` (LSP ``joints.mat``), COCO keypoints JSON (a dict with ``annotations``; the
        layout follows the category keypoint names: 17 COCO names -> ``"coco"``, 14 LSP
        names -> ``"lsp"``), an LSP JSON list, or the LSP dict form ``{"layout": "lsp"}``.
    images : str or Path, optional
        The folder that image file names are relative to (its ``images`` subfolder is tried
        too). Default: the annotation file's folder.

    Returns
    -------
    list of ImageAnnotations
        In file order. People with no labelled joint are dropped; images with no people are
        kept with ``people=[]``.

    Raises
    ------
    AnnotationError
        The file is unreadable or of unknown form; keypoint names are unknown; an entry is
        malformed (message names the file, the image and the annotation index); an image
        file is missing (message names the annotation file and the image).
    """
    path = Path(path)
    finder = _ImageFinder(path, images)
    if path.suffix.lower() == ".mat":
        return _load_lsp_mat(path, finder)
    data = _read_json(path)
    if isinstance(data, dict) and "annotations" in data:
        return _load_coco(path, data, finder)
    if isinstance(data, list):
        return _load_lsp_json(path, data, finder)
    if isinstance(data, dict) and "layout" in data:
        if str(data["layout"]).lower() != "lsp":
            raise AnnotationError(f"{path}: unknown layout {data['layout']!r} (expected 'lsp')")
        names = data.get("joints")
        if names is not None and (not isinstance(names, list)
                                  or [_norm_name(n) for n in names] != list(LSP_JOINTS)):
            raise AnnotationError(f"{path}: joint names {names} are not the LSP joints in order "
                                  f"{list(LSP_JOINTS)}")
        images_list = data.get("images")
        if not isinstance(images_list, list):
            raise AnnotationError(f"{path}: 'images' must be a list")
        return _load_lsp_json(path, images_list, finder)
    raise AnnotationError(f"{path}: not a recognised pose annotation file (expected COCO "
                          "keypoints JSON with 'annotations', an LSP JSON list, "
                          "{'layout': 'lsp', ...} or an LSP joints.mat)")


def _load_coco(path: Path, data: dict, finder: _ImageFinder) -> list[ImageAnnotations]:
    cats = data.get("categories") or []
    layouts: dict[Any, tuple[str, np.ndarray]] = {}
    for c in cats:
        if isinstance(c, dict) and c.get("keypoints"):
            label = c.get("name", c.get("id"))
            layouts[c.get("id")] = _layout_of(c["keypoints"], f"{path}: category {label!r}")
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
        try:
            im_id = _int_or_none(im.get("id"), "id")
        except ValueError as exc:
            raise AnnotationError(f"{path}: {where}: {exc}") from None
        name, p = finder.find(im["file_name"])
        w, h = _size(im, p, path, where)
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
        try:
            kp = _triplets(a.get("keypoints"), len(order), "keypoints")[order]
            v = kp[:, 2]
            if not np.isin(v, (0, 1, 2)).all():
                raise ValueError(f"keypoint visibility must be 0, 1 or 2, got "
                                 f"{sorted(set(v.tolist()) - {0.0, 1.0, 2.0})}")
            bbox = _bbox_of(a, "annotation")
            ann_id = _int_or_none(a.get("id"), "id")
        except ValueError as exc:
            raise AnnotationError(f"{path}: {where}: {exc}") from None
        if not (v > 0).any():
            continue
        extra = {key: val for key, val in a.items() if key not in _COCO_OWN}
        rec.people.append(PersonAnnotation(kp[:, :2], v.astype(int), layout, bbox, ann_id, extra))
    return out


def _load_lsp_json(path: Path, entries: list, finder: _ImageFinder) -> list[ImageAnnotations]:
    out: list[ImageAnnotations] = []
    by_name: dict[str, ImageAnnotations] = {}
    for k, e in enumerate(entries):
        if not isinstance(e, dict) or not isinstance(e.get("image"), str):
            raise AnnotationError(f"{path}: entry {k} has no 'image' file name")
        where = f"image {e['image']!r} (entry {k})"
        rec = by_name.get(e["image"])
        if rec is None:
            name, p = finder.find(e["image"])
            w, h = _size(e, p, path, where)
            try:
                im_id = _int_or_none(e.get("id"), "id")
            except ValueError as exc:
                raise AnnotationError(f"{path}: {where}: {exc}") from None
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
            try:
                if not isinstance(person, dict):
                    raise ValueError("must be an object with 'joints'")
                j = _triplets(person.get("joints"), len(LSP_JOINTS), "joints")
                if not np.isin(j[:, 2], (0, 1, 2)).all():
                    raise ValueError("joint flags must be 1 (visible) or 0 (not visible)")
                bbox = _bbox_of(person, "person")
                pid = _int_or_none(person.get("id"), "id") if person is not e else None
            except ValueError as exc:
                raise AnnotationError(f"{path}: {where}, {label}: {exc}") from None
            vis = _lsp_flags_to_visibility(j[:, :2], j[:, 2] > 0)
            if not (vis > 0).any():
                continue
            skip = _LSP_OWN | ({"image", "width", "height", "people", "id"} if person is e else set())
            extra = {key: val for key, val in person.items() if key not in skip}
            rec.people.append(PersonAnnotation(j[:, :2], vis, "lsp", bbox, pid, extra))
    return out


def _load_lsp_mat(path: Path, finder: _ImageFinder) -> list[ImageAnnotations]:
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
        w, h = _image_size(p, path)
        vis = _lsp_flags_to_visibility(xyv[i, :, :2], visible[i])
        xy = np.where(vis[:, None] > 0, xyv[i, :, :2], 0.0)
        people = [PersonAnnotation(xy, vis, "lsp")] if (vis > 0).any() else []
        out.append(ImageAnnotations(name, p, w, h, people, None))
    return out


# --------------------------------------------------------------------------- checks


def skip_reason(person: PersonAnnotation, width: int, height: int, min_height_px: float = 64.0,
                required=("left_hip", "right_hip")) -> str | None:
    """Why a person cannot be worked with, or None when it can.

    Parameters
    ----------
    person : PersonAnnotation
    width, height : int
        Image size in pixels.
    min_height_px : float
        Smallest :meth:`PersonAnnotation.height_px` accepted, pixels.
    required : sequence of str
        Joint names that must be labelled.

    Returns
    -------
    str or None
        A short reason: ``"only K labelled joints (need 6)"``, ``"hips not labelled"`` (or
        ``"<names> not labelled"``), ``"joint right_wrist outside the image (x=.., y=..)"``
        (labelled joints; the image spans [0, width] x [0, height] and 1 px more is
        tolerated: x in [-1, width + 1], y in [-1, height + 1]),
        ``"too small: 40 px tall (need 64)"``.
    """
    n = int((person.visibility > 0).sum())
    if n < MIN_LABELLED_JOINTS:
        return f"only {n} labelled joints (need {MIN_LABELLED_JOINTS})"
    missing = [r for r in required if person.joint(r) is None]
    if missing:
        if set(missing) == {"left_hip", "right_hip"}:
            return "hips not labelled"
        return f"{', '.join(missing)} not labelled"
    tol = 1.0
    for name, (x, y), v in zip(person.names, person.joints, person.visibility):
        if v > 0 and not (-tol <= x <= width + tol and -tol <= y <= height + tol):
            return f"joint {name} outside the image (x={x:.0f}, y={y:.0f})"
    h = person.height_px()
    if h < min_height_px:
        return f"too small: {h:.0f} px tall (need {min_height_px:.0f})"
    return None


# --------------------------------------------------------------------------- conversion


def convert(person: PersonAnnotation, layout: str) -> PersonAnnotation:
    """The person in another joint layout.

    Parameters
    ----------
    person : PersonAnnotation
    layout : str
        ``"coco"`` or ``"lsp"``.

    Returns
    -------
    PersonAnnotation
        Shared limb joints (shoulders, elbows, wrists, hips, knees, ankles) copied with their
        visibility. COCO -> LSP: neck = midpoint of the shoulders when both are labelled
        (visible only when both are); head top is not derivable (visibility 0, at (0, 0)).
        LSP -> COCO: the face points are not derivable (visibility 0); neck and head top are
        lost. Bbox, id and extra are kept. Same layout: an unchanged copy.
    """
    if layout not in _LAYOUTS:
        raise ValueError(f"unknown joint layout {layout!r} (known: coco, lsp)")
    src = person.names
    dst = _LAYOUTS[layout]
    joints = np.zeros((len(dst), 2))
    vis = np.zeros(len(dst), int)
    for i, name in enumerate(dst):
        if name in src:
            k = src.index(name)
            joints[i], vis[i] = person.joints[k], person.visibility[k]
    if layout == "lsp" and person.layout != "lsp":
        ls, rs = src.index("left_shoulder"), src.index("right_shoulder")
        if person.visibility[ls] > 0 and person.visibility[rs] > 0:
            n = dst.index("neck")
            joints[n] = 0.5 * (person.joints[ls] + person.joints[rs])
            vis[n] = min(person.visibility[ls], person.visibility[rs])
    return PersonAnnotation(joints, vis, layout, person.bbox, person.id,
                            copy.deepcopy(person.extra))


# --------------------------------------------------------------------------- writing


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _dump(path, payload) -> Path:
    """Write ``payload`` as JSON to ``path`` atomically (the old file survives any failure)."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=1, allow_nan=False, default=_json_default)
            fh.write("\n")
    except (TypeError, ValueError) as exc:
        raise AnnotationError(f"{path}: cannot write the annotations ({exc})") from exc
    return path


def _fmt(v: float):
    """A pixel value as an int when it is whole (keeps integer COCO files integer)."""
    f = float(v)
    return int(f) if f.is_integer() else f


def _next_ids(used: Iterable[int | None]):
    taken = {u for u in used if u is not None}
    nxt = max(taken, default=0) + 1
    while True:
        yield nxt
        nxt += 1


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
    image_ids = _next_ids(im.id for im in images)
    ann_ids = _next_ids(p.id for im in images for p in im.people)
    out_images, out_anns = [], []
    for im in images:
        im_id = im.id if im.id is not None else next(image_ids)
        out_images.append({"id": im_id, "file_name": im.file_name, "width": int(im.width),
                           "height": int(im.height)})
        for person in im.people:
            p = convert(person, "coco")
            kp = [c for (x, y), v in zip(p.joints, p.visibility)
                  for c in ((_fmt(x), _fmt(y), int(v)) if v > 0 else (0, 0, 0))]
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
    return _dump(path, payload)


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
            joints = [[_fmt(x), _fmt(y), 1 if v == 2 else 0] if v > 0 else [0, 0, 0]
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
    return _dump(path, {"layout": "lsp", "joints": list(LSP_JOINTS), "images": out})
