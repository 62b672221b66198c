"""The pose annotation model for ``vizcraft augment``: people's 2D joints in two layouts,
their checks and conversion. (The files are read and written by :mod:`.coco` and :mod:`.lsp`;
:mod:`.annotations` picks the reader.)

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
    ``{"layout": "lsp", "joints": [...], "images": [...]}`` that :func:`~.lsp.write_lsp` writes,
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..body.coco import COCO_JOINTS, in_keypoint_order

__all__ = [
    "COCO_JOINTS",
    "LAYOUTS",
    "LSP_JOINTS",
    "MIN_LABELLED_JOINTS",
    "AnnotationError",
    "ImageAnnotations",
    "PersonAnnotation",
    "convert",
    "layout_of",
    "norm_name",
    "skip_reason",
]

LSP_JOINTS: tuple[str, ...] = (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "right_wrist", "right_elbow", "right_shoulder", "left_shoulder", "left_elbow", "left_wrist",
    "neck", "head_top",
)
# A person needs at least this many labelled joints to be worked with (see skip_reason).
MIN_LABELLED_JOINTS = 6

# layout name -> its joint names, in order
LAYOUTS = {"coco": COCO_JOINTS, "lsp": LSP_JOINTS}
# Fitter confidence for visibility 0 / 1 / 2.
_CONFIDENCE = np.array([0.0, 0.5, 1.0])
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
        if self.layout not in LAYOUTS:
            raise ValueError(f"unknown joint layout {self.layout!r} (known: coco, lsp)")
        n = len(LAYOUTS[self.layout])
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
        return LAYOUTS[self.layout]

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
        return (in_keypoint_order(self.names, self.joints),
                in_keypoint_order(self.names, _CONFIDENCE[self.visibility]))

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


# --------------------------------------------------------------------------- joint names


def _tight_bbox(joints: np.ndarray, vis: np.ndarray):
    lab = vis > 0
    if not lab.any():
        return None
    lo, hi = joints[lab].min(0), joints[lab].max(0)
    return (float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def norm_name(name) -> str:
    """A keypoint name as the layouts spell it (lower case, underscores, head aliases)."""
    n = str(name).strip().lower().replace(" ", "_").replace("-", "_")
    return _NAME_ALIASES.get(n, n)


def layout_of(names, where: str) -> tuple[str, np.ndarray]:
    """Layout of a list of keypoint names, and for each layout joint its index in ``names``."""
    norm = [norm_name(n) for n in names]
    for layout, ref in LAYOUTS.items():
        if len(norm) == len(ref) and set(norm) == set(ref):
            return layout, np.array([norm.index(r) for r in ref])
    raise AnnotationError(
        f"{where}: keypoint names {list(names)} are neither the 17 COCO joints "
        f"{list(COCO_JOINTS)} nor the 14 LSP joints {list(LSP_JOINTS)}")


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
    if layout not in LAYOUTS:
        raise ValueError(f"unknown joint layout {layout!r} (known: coco, lsp)")
    src = person.names
    dst = LAYOUTS[layout]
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
