"""New training images of an annotated person: other body shapes, nearby poses (thesis 4.7).

For each annotated person (:func:`prepare_person`, once):

1. fit the body model to the annotated joints (and the person mask, given or cut out by
   GrabCut around the projected fitted model);
2. build the person's 2D mesh with bounded biharmonic weights over the projected skeleton,
   fill the background behind them (the background's straight lines continued across the
   hole, :func:`fill_hole`), find which limbs hang free in the image (neither
   occluded nor occluding) and which motion-capture poses lie within the pose radius.

For each sample (:func:`synthesize`):

3. pose: the free limbs take a database pose's joint rotations; the mesh is skinned to the
   new projected bones and rendered with the person's own pixels as a layer (colour and
   opacity);
4. shape: a body drawn from the shape distribution around the fitted one, applied to the
   layer with the reshape tool's model-driven MLS warp (the fitted body in the new pose ->
   the new body); the layer is then laid over the filled (or a new) background, which never
   moves, so a moved limb leaves no remnant and the background's lines stay straight;
5. labels: every annotated point is carried through both deformations exactly - the pose
   step by its barycentric place in the mesh, the warp by inverting its backward map - so
   the labels are the images of the original labels, not re-predicted joints.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch
from scipy.ndimage import map_coordinates

from ..body.detect import PersonObservation
from ..body.fit import BodyFit, FitSettings, fit_person, single_thread
from ..body.model import KEYPOINTS, POSE_JOINTS, body_model
from ..body.shape_space import shape_space
from ..reshape.controls import BODY_PARTS, part_of_vertices
from ..reshape.masks import grabcut_refine
from ..reshape.photo import warp_person
from .background import BACKGROUND_FILLS, HOLE_RIM_PX, background_hole, fill_hole
from .mesh2d import PersonMesh, bone_transform, map_points, person_mesh, render_mesh

__all__ = ["AugmentSettings", "PreparedPerson", "Variation", "Sample", "SkipPerson",
           "prepare_person", "choose_variation", "synthesize", "invert_backward_map",
           "LIMBS", "skeleton_bones", "limb_overlaps", "carried_alpha", "free_limbs", "limb_errors",
           "labelled_limbs", "vacated_region", "head_regions"]

log = logging.getLogger(__name__)

_K = {name: i for i, name in enumerate(KEYPOINTS)}
_J = {name: i for i, name in enumerate(POSE_JOINTS)}

# limb -> (its pose joints, its bones as keypoint pairs, its body parts, the joint it hangs from)
LIMBS = {
    "arm.L": (("upperarm01.L", "lowerarm01.L"),
              {"upperarm.L": ("left_shoulder", "left_elbow"), "forearm.L": ("left_elbow", "left_wrist")},
              ("upperarm.L", "forearm.L", "hand.L"), "left_shoulder"),
    "arm.R": (("upperarm01.R", "lowerarm01.R"),
              {"upperarm.R": ("right_shoulder", "right_elbow"), "forearm.R": ("right_elbow", "right_wrist")},
              ("upperarm.R", "forearm.R", "hand.R"), "right_shoulder"),
    "leg.L": (("upperleg01.L", "lowerleg01.L", "foot.L"),
              {"thigh.L": ("left_hip", "left_knee"), "shin.L": ("left_knee", "left_ankle"),
               "foot.L": ("left_ankle", "left_big_toe")},
              ("thigh.L", "shin.L", "foot.L"), "left_hip"),
    "leg.R": (("upperleg01.R", "lowerleg01.R", "foot.R"),
              {"thigh.R": ("right_hip", "right_knee"), "shin.R": ("right_knee", "right_ankle"),
               "foot.R": ("right_ankle", "right_big_toe")},
              ("thigh.R", "shin.R", "foot.R"), "right_hip"),
}

# A piece of the person mask over a limb counts when it holds at least this share of the
# limb's fitted area: a few stray pixels of the mask's outline are no piece of the limb.
LIMB_PIECE_SHARE = 0.02
# Where a person mask comes from (PreparedPerson.mask_source).
MASK_SOURCES = ("given", "annotation", "grabcut")

# The limb bones whose labelled ends are both visible lie on the person all along (a
# shoulder is labelled at the outline, not inside): GrabCut keeps them as person.
SURE_BONES = (("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"), ("left_hip", "left_knee"),
              ("right_hip", "right_knee"), ("left_knee", "left_ankle"), ("right_knee", "right_ankle"))

# Annotated shoulders (and pelvis/thorax points) sit where annotators see them, not at the
# skeleton's joints (thesis 4.7): the fit trusts them less than the limb joints.
ANNOTATION_CONFIDENCE = {"left_shoulder": 0.3, "right_shoulder": 0.3}

# The joints a pose distance averages over (as in the pose database).
DISTANCE_JOINTS = ("nose", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                   "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
                   "right_knee", "left_ankle", "right_ankle")


class SkipPerson(ValueError):
    """A person that cannot be varied (the message is the reason, for the log)."""


@dataclass
class AugmentSettings:
    """What to vary and how much.

    shape_sigma : size of the shape offset, in population standard deviations (0: no shape
        change); pose_radius_mm : largest mean 3D joint distance of a database pose to the
        pose with only the moved limbs taken from the database (0 or no database: no pose
        change); the database pose as a whole must lie within ``whole_pose_factor`` times
        that radius of the fitted pose; min_pose_move : a pose variant must
        move its limbs' joints by at least this share of the body height on average;
    keep_labelled_limbs : GrabCut keeps the labelled forearms, thighs and shins as person
        (:data:`SURE_BONES`; False: GrabCut around the fitted body alone, for comparison);
    max_limb_error : a limb moves only when the fit puts each of its labelled joints within
        this share of the body height of its label (else the moved limb and its new labels
        would be off the person);
    n_mesh_vertices : size of the person's 2D mesh;
    background_fill : how the background behind the person is filled (:func:`fill_hole`:
        ``"lines"`` continues the background's straight lines across, ``"telea"`` is plain
        Telea inpainting, for comparison).
    """
    shape_sigma: float = 1.5
    pose_radius_mm: float = 90.0
    min_pose_move: float = 0.05
    max_limb_error: float = 0.05
    keep_labelled_limbs: bool = True
    shape_components: int = 10
    max_shape_sigma: float = 3.0
    n_mesh_vertices: int = 1500
    pose_tries: int = 12
    whole_pose_factor: float = 2.0
    background_fill: str = "lines"
    fit: FitSettings = field(default_factory=FitSettings)

    def __post_init__(self):
        if self.background_fill not in BACKGROUND_FILLS:
            raise ValueError(f"unknown background fill {self.background_fill!r}; choose from {BACKGROUND_FILLS}")


@dataclass
class PreparedPerson:
    """One annotated person ready for sampling (see :func:`prepare_person`)."""
    image: np.ndarray                  # (H, W, 3) uint8 the source image
    fit: BodyFit
    mask: np.ndarray                   # (H, W) bool person mask
    cover: np.ndarray                  # (H, W) bool mask a little wider (moves with them)
    background: np.ndarray             # (H, W, 3) uint8 the image with the person inpainted
    mesh: PersonMesh | None            # None: it could not be skinned (no pose changes)
    free_limbs: tuple[str, ...]
    limb_reasons: dict[str, str]
    limb_distances: dict[str, np.ndarray]   # free limb -> (N,) summed joint motion (m) of
                                            # every database pose applied to that limb only
    mask_source: str = "given"
    pose_radius_m: float = 0.09
    notices: list[str] = field(default_factory=list)
    fitted_silhouette: np.ndarray | None = None    # (H, W) bool the fitted body's silhouette
    others: np.ndarray | None = None   # (H, W) bool other people in view, kept as they are

    @property
    def height_px(self) -> float:
        return self.fit.height_px

    def pose_distances(self, limbs) -> np.ndarray:
        """(N,) mean 3D joint distance (m) between the fitted pose and each database pose
        applied to ``limbs`` (the other joints keep the fitted pose)."""
        if not self.limb_distances:
            return np.zeros(0)
        return sum(self.limb_distances[limb] for limb in limbs) / len(DISTANCE_JOINTS)

    @property
    def pose_in_range(self) -> bool:
        """Whether any database pose, on any free limb, is within the settings' radius."""
        return bool(self.limb_distances) and any(
            (self.pose_distances([limb]) <= self.pose_radius_m).any() for limb in self.free_limbs)


@dataclass
class Variation:
    """One sample's change: PCA shape offset (sigma units, (M,)), new pose rotations
    (13, 3), the limbs moved and where their pose came from."""
    shape_offset: np.ndarray
    rotvecs: np.ndarray
    moved_limbs: tuple[str, ...] = ()
    pose_source: str | None = None
    pose_distance_mm: float | None = None
    notes: list[str] = field(default_factory=list)

    def record(self) -> dict:
        sp = shape_space()
        return {"shape_offset_sigma": [round(float(v), 4) for v in self.shape_offset],
                "shape_offset_norm_sigma": round(float(np.linalg.norm(self.shape_offset)), 4),
                "moved_limbs": list(self.moved_limbs), "pose_source": self.pose_source,
                "pose_distance_mm": None if self.pose_distance_mm is None else round(self.pose_distance_mm, 1),
                "attribute_change": {a: round(float(v), 2) for a, v in zip(
                    sp.registry.names(), sp.predict_attributes(self.shape_offset * sp.stdev)[0]
                    - sp.predict_attributes(np.zeros(sp.n_components))[0])},
                "notes": list(self.notes)}


@dataclass
class Sample:
    """A generated image: (H, W, 3) uint8, the varied person's mask, where every input point
    went (``map_points``), and the variation."""
    image: np.ndarray
    mask: np.ndarray
    variation: Variation
    pose_map: object = None            # callable (N, 2) -> (N, 2): the pose step
    warp_maps: tuple | None = None     # backward maps of the shape step
    joint_motion: float = 0.0          # mean moved-joint displacement / body height

    def map_points(self, points: np.ndarray, on_person: bool = True) -> np.ndarray:
        """Where points (N, 2) of the source image are in this sample: points on the varied
        person go through the pose step and the warp; others stay where they are (only the
        person's layer moves, the background under it does not)."""
        p = np.asarray(points, float).reshape(-1, 2)
        if not on_person:
            return p.copy()
        if self.pose_map is not None:
            p = self.pose_map(p)
        if self.warp_maps is not None:
            p = invert_backward_map(p, *self.warp_maps)
        return p


# -- geometry helpers --------------------------------------------------------------------

def skeleton_bones(keypoints_2d: np.ndarray) -> dict[str, np.ndarray]:
    """The 2D skeleton (name -> (k, 2) polyline, pixels) from projected model keypoints (23, 2):
    a torso (hip line, spine, shoulder line), a head, and each limb's bones."""
    P = lambda n: np.asarray(keypoints_2d[_K[n]], float)  # noqa: E731
    hips = (P("left_hip") + P("right_hip")) / 2
    shoulders = (P("left_shoulder") + P("right_shoulder")) / 2
    bones = {"torso": np.array([P("left_hip"), P("right_hip"), hips, shoulders,
                                P("left_shoulder"), P("right_shoulder")]),
             "head": np.array([shoulders, P("nose")])}
    for limb in LIMBS.values():
        for bone, (a, b) in limb[1].items():
            bones[bone] = np.array([P(a), P(b)])
    return bones


@dataclass
class _Posed:
    vertices: np.ndarray     # (V, 3)
    keypoints: np.ndarray    # (23, 3)
    uv: np.ndarray           # (V, 2)
    kp_uv: np.ndarray        # (23, 2)


def _pose(coefficients: np.ndarray, rotvecs: np.ndarray, fit: BodyFit) -> _Posed:
    bm = body_model()
    with torch.no_grad(), single_thread():
        out = bm.forward(torch.as_tensor(coefficients)[None], torch.as_tensor(rotvecs, dtype=bm.dtype)[None])
    v, k = out["vertices"][0].numpy(), out["keypoints"][0].numpy()
    return _Posed(v, k, fit.camera.project(v), fit.camera.project(k))


_PART_FACES: dict = {}


def _limb_faces() -> dict[str, np.ndarray]:
    """Face indices of each limb (by the parts of their vertices) and of the rest of the body."""
    if not _PART_FACES:
        faces = body_model().faces
        part = part_of_vertices()[faces[:, 0]]
        names = list(BODY_PARTS)
        used = np.zeros(len(faces), bool)
        for limb, (_, _, parts, _) in LIMBS.items():
            sel = np.isin(part, [names.index(p) for p in parts])
            _PART_FACES[limb] = np.flatnonzero(sel)
            used |= sel
        _PART_FACES["rest"] = np.flatnonzero(~used)
    return _PART_FACES


def _fill(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    img = np.zeros((h, w), np.uint8)
    tris = np.round(uv[faces] * 4).astype(np.int32)       # 2 bits of sub-pixel precision
    cv2.fillPoly(img, list(tris), 1, lineType=cv2.LINE_8, shift=2)
    return img > 0


def _limbs_area(uv: np.ndarray, limbs, size: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the body's ``limbs`` filled at projected vertices ``uv`` (V, 2)."""
    groups = _limb_faces()
    return _fill(uv, body_model().faces[np.concatenate([groups[limb] for limb in limbs])], size)


def limb_overlaps(uv: np.ndarray, kp_uv: np.ndarray, size: tuple[int, int],
                  height_px: float) -> dict[str, float]:
    """For each limb, the share of its projected area that overlaps the rest of the body
    (torso, head and the other limbs) away from the joint it hangs from: ~0 for a limb hanging
    free in the image, large for one in front of or behind the body."""
    faces = body_model().faces
    groups = _limb_faces()
    masks = {name: _fill(uv, faces[idx], size) for name, idx in groups.items()}
    out = {}
    h, w = size[1], size[0]
    yy, xx = np.mgrid[0:h, 0:w]
    for limb, (_, _, _, root) in LIMBS.items():
        others = masks["rest"].copy()
        for other in LIMBS:
            if other != limb:
                others |= masks[other]
        # the limb always touches the body where it joins it
        radius = (0.07 if limb.startswith("arm") else 0.11) * height_px
        cx, cy = kp_uv[_K[root]]
        near_root = (xx - cx) ** 2 + (yy - cy) ** 2 < radius ** 2
        area = masks[limb].sum()
        out[limb] = float((masks[limb] & others & ~near_root).sum() / max(area, 1))
    return out


def invert_backward_map(points: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
                        iterations: int = 30, tol: float = 1e-3) -> np.ndarray:
    """Where source points (N, 2) land under a warp given by its backward maps (output pixel
    -> source pixel, as for ``cv2.remap``): solves ``map(x) = p`` by fixed-point iteration
    (the maps are smooth and close to the identity)."""
    p = np.asarray(points, float).reshape(-1, 2)
    x = p.copy()
    for _ in range(iterations):
        coords = [x[:, 1], x[:, 0]]
        mx = map_coordinates(map_x, coords, order=1, mode="nearest")
        my = map_coordinates(map_y, coords, order=1, mode="nearest")
        r = p - np.c_[mx, my]
        x = x + r
        if np.abs(r).max() < tol:
            break
    return x


# The pixels just outside the person mask that move with a limb carry this share of their
# own colour over the new background (the rest fades in from it): they are mostly the old
# background, with a little of the anti-aliased outline.
CARRIED_RIM_ALPHA = 0.4


def carried_alpha(mask: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1]: how much of each source pixel a moved limb carries - 1 on the
    person ``mask``, :data:`CARRIED_RIM_ALPHA` on the ring of ``cover`` (H, W) bool just
    outside it, 0 beyond (the rest of ``cover`` only keeps the mesh's outline smooth)."""
    m8 = np.asarray(mask, bool).astype(np.uint8)
    ring = (cv2.dilate(m8, np.ones((3, 3), np.uint8)) > 0) & np.asarray(cover, bool) & ~np.asarray(mask, bool)
    return np.where(m8 > 0, 1.0, np.where(ring, CARRIED_RIM_ALPHA, 0.0)).astype(np.float32)


# -- per person ------------------------------------------------------------------------

def prepare_person(image: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray,
                   mask: np.ndarray | None = None, database=None,
                   settings: AugmentSettings | None = None, others_mask: np.ndarray | None = None,
                   progress=None, name: str = "image", joints_3d: np.ndarray | None = None,
                   head_line: np.ndarray | None = None, mask_source: str = "given") -> PreparedPerson:
    """Fit and prepare one annotated person.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    keypoints, confidence : (23, 2) pixels and (23,) in [0, 1] in the fitter's
        :data:`~vizcraft.body.model.KEYPOINTS` order (see ``PersonAnnotation.fitter_keypoints``)
    mask : (H, W) bool person mask, or None (GrabCut from the fitted model)
    mask_source : what ``mask`` is (:data:`MASK_SOURCES`): "given" (exact, fitted from the
        start) or "annotation" (a dataset's segmentation, fitted after the labels and only
        where it keeps the fit on them, as GrabCut's is)
    database : a :class:`~vizcraft.augment.pose_database.PoseDatabase` (None: no pose change)
    others_mask : (H, W) bool pixels of other people in view, kept out of this person's GrabCut
        mask and as they are in the samples
    joints_3d : (23, 3) a given 3D pose (metres, camera axes x right, y down, z away; NaN
        where unknown): the fit takes its relative joint depths (else depth comes from priors)
    head_line : (2, 2) pixels, the labelled neck and head top of a layout without face points
        (LSP): the fit has no keypoint on such a head and may turn it out of its place, so the
        head along this line joins GrabCut's rough mask and its core is kept as person
    """
    s = settings or AugmentSettings()
    h, w = image.shape[:2]
    conf = np.asarray(confidence, float).copy()
    for k, scale in ANNOTATION_CONFIDENCE.items():
        conf[_K[k]] *= scale
    ok = conf > 0
    kp = np.asarray(keypoints, float)
    x0, y0 = kp[ok].min(0)
    x1, y1 = kp[ok].max(0)
    box = (float(x0), float(y0), float(x1 - x0), float(y1 - y0))
    notices = []
    if mask_source not in MASK_SOURCES:
        raise ValueError(f"unknown mask source {mask_source!r}; choose from {MASK_SOURCES}")
    if mask is None:
        mask_source = "grabcut"
    # a given mask is trusted from the start; an annotated or GrabCut one comes after the
    # labels, and must not pull the fit off them (a limb it misses, a coarse polygon)
    obs = PersonObservation(kp, conf, mask if mask_source == "given" else None, box, (w, h), "annotation",
                            joints_3d=joints_3d)
    fit = fit_person(obs, s.fit, progress=progress)
    if mask is None:
        rough = fit.silhouette()
        sure = np.zeros((h, w), bool)
        if s.keep_labelled_limbs:
            sure = labelled_limbs(kp, np.asarray(confidence, float), (w, h), fit.height_px)
        if head_line is not None:
            head, core = head_regions(head_line, (w, h), fit.height_px)
            rough |= head
            sure |= core
        if others_mask is not None:
            rough &= ~others_mask
            sure &= ~others_mask
        mask = grabcut_refine(image, rough, sure=sure)
        if others_mask is not None:
            mask &= ~others_mask
        if mask.sum() < 0.5 * rough.sum():
            notices.append(f"{name}: GrabCut kept too little of the fitted body; using the model's silhouette")
            mask = rough
    mask = np.asarray(mask, bool)
    if mask.sum() < 64:
        raise SkipPerson(f"{name}: the person mask has only {int(mask.sum())} pixels")
    if mask_source != "given":
        obs = replace(obs, mask=mask)
        short = replace(s.fit, iterations=(0, 20, 20, 60))
        refit = fit_person(obs, short, init=fit)
        before, after = limb_errors(fit, kp, conf), limb_errors(refit, kp, conf)
        # a mask that misses part of a limb (a dark sock GrabCut gives to the shadow) pulls
        # the fitted limb off its labels: the labels win
        lost = [limb for limb in LIMBS if after[limb] > s.max_limb_error >= before[limb]]
        if lost:
            notices.append(f"{name}: fitting the person mask pulled {', '.join(lost)} off the labels "
                           f"({max(after[limb] for limb in lost):.0%} of the height); kept the fit to the labels")
        else:
            fit = refit
    cover = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    silhouette = fit.silhouette()
    background = fill_hole(image, background_hole(mask, silhouette), s.background_fill)
    free, reasons = free_limbs(fit, kp, conf, mask, s.max_limb_error)
    try:
        mesh = person_mesh(cover, skeleton_bones(fit.keypoints_2d), s.n_mesh_vertices)
    except ValueError as e:
        # the mesh only carries moved limbs: without it the person still takes shape changes
        mesh = None
        reasons.update({limb: str(e) for limb in free})
        free = []
        notices.append(f"{name}: {e}; no pose changes")
    limb_distances = {}
    if database is not None and len(database) and s.pose_radius_mm > 0 and free:
        limb_distances = _limb_distances(fit, database, free)
        # Only limbs move, but the pose they come from must resemble the fitted one as a
        # whole (within twice the radius): a kick or a crouch does not lend a standing
        # person its leg.
        similar, _ = database.nearby(fit.lam, fit.rotvecs, s.whole_pose_factor * s.pose_radius_mm / 1000.0)
        unlike = np.ones(len(database), bool)
        unlike[similar] = False
        for d in limb_distances.values():
            d[unlike] = np.inf
    return PreparedPerson(image, fit, mask, cover, background, mesh, tuple(free), reasons,
                          limb_distances, mask_source, s.pose_radius_mm / 1000.0, notices, silhouette,
                          None if others_mask is None else np.asarray(others_mask, bool))


def free_limbs(fit: BodyFit, keypoints: np.ndarray, confidence: np.ndarray, mask: np.ndarray,
               max_limb_error: float = 0.05) -> tuple[list[str], dict[str, str]]:
    """The limbs of :data:`LIMBS` a pose change may move, and for each other one why not: it
    overlaps the rest of the body (occluded or occluding), the fit puts one of its labelled
    joints more than ``max_limb_error`` of the height off its label (``keypoints`` (23, 2),
    ``confidence`` (23,)), its fitted joints are not on the person ``mask`` (H, W), or the
    mask over it is in pieces (:func:`limb_pieces`: something in front of part of it)."""
    w, h = fit.image_size
    uv = fit.project(fit.vertices)
    overlaps = limb_overlaps(uv, fit.keypoints_2d, (w, h), fit.height_px)
    errors = limb_errors(fit, keypoints, confidence)
    free, reasons = [], {}
    for limb, share in overlaps.items():
        if share > 0.04:
            reasons[limb] = f"overlaps the body ({share:.0%} of it)"
        elif errors[limb] > max_limb_error:
            reasons[limb] = f"the fit puts a joint {errors[limb]:.0%} of the height off its label"
        elif not _limb_inside(fit.keypoints_2d, limb, mask):
            reasons[limb] = "its joints are not on the person mask"
        elif (pieces := limb_pieces(uv, limb, mask, (w, h))) > 1:
            reasons[limb] = (f"the person mask over it is in {pieces} pieces (something in front of part "
                             "of it): moved, it would tear")
        else:
            free.append(limb)
    return free, reasons


def limb_pieces(uv: np.ndarray, limb: str, mask: np.ndarray, size: tuple[int, int],
                least_share: float = LIMB_PIECE_SHARE) -> int:
    """How many pieces the person ``mask`` (H, W) bool is in over the fitted ``limb``
    (projected body vertices ``uv`` (V, 2); its area grown by 3 px): the 8-connected parts
    of at least ``least_share`` of the limb's area. A limb seen whole is one piece; one that
    someone the annotation does not segment stands in front of shows on either side of them,
    and a pose change would move its pieces apart with the background filled between."""
    area = _limbs_area(uv, [limb], size)
    near = cv2.dilate(area.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    _, _, stats, _ = cv2.connectedComponentsWithStats((near & np.asarray(mask, bool)).astype(np.uint8), connectivity=8)
    return int((stats[1:, cv2.CC_STAT_AREA] >= least_share * max(int(area.sum()), 1)).sum())


def head_regions(head_line: np.ndarray, size: tuple[int, int], height_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The head of a person labelled at the neck and the head top (``head_line`` (2, 2)
    pixels; ``size`` (W, H)): (H, W) bool a head-wide band from the neck to the crown (a
    head is about 0.7 of its neck-to-crown length wide; it ends at the crown, which is
    labelled on the outline, where a thick line's round cap would reach past it), and its
    core, the line's lower 85 %, ``0.015 * height_px`` wide."""
    w, h = size
    neck, top = np.asarray(head_line, float)
    along = top - neck
    length = float(np.linalg.norm(along))
    band = np.zeros((h, w), np.uint8)
    core = np.zeros((h, w), np.uint8)
    if length > 0:
        side = np.array([-along[1], along[0]]) / length * 0.35 * length
        corners = np.array([neck - side, neck + side, top + side, top - side])
        cv2.fillPoly(band, [np.rint(corners).astype(np.int32)], 1)
    pt = lambda p: tuple(np.rint(p).astype(int))  # noqa: E731
    cv2.line(core, pt(neck), pt(neck + 0.85 * along), 1, max(2, int(round(0.015 * height_px))))
    return band > 0, core > 0


def limb_errors(fit: BodyFit, keypoints: np.ndarray, confidence: np.ndarray) -> dict[str, float]:
    """Per limb of :data:`LIMBS`, the largest distance of a labelled joint (confidence > 0;
    the shoulder, labelled at the outline, left out) from the fit's, as a share of the body's
    pixel height (0 when none is labelled)."""
    d = np.linalg.norm(fit.keypoints_2d - np.asarray(keypoints, float), axis=1) / fit.height_px
    out = {}
    for limb, (_, bones, _, _) in LIMBS.items():
        ids = [_K[n] for n in {n for pair in bones.values() for n in pair} if n not in ANNOTATION_CONFIDENCE]
        ids = [i for i in ids if confidence[i] > 0]
        out[limb] = float(d[ids].max()) if ids else 0.0
    return out


def labelled_limbs(keypoints: np.ndarray, confidence: np.ndarray, size: tuple[int, int],
                   height_px: float, thickness: float = 0.015) -> np.ndarray:
    """(H, W) bool: the :data:`SURE_BONES` whose two ends are labelled visible (confidence
    1), drawn ``thickness`` x ``height_px`` wide (at least 2 px). ``keypoints`` (23, 2)
    pixels and ``confidence`` (23,) in the fitter's order; ``size`` (W, H)."""
    w, h = size
    out = np.zeros((h, w), np.uint8)
    t = max(2, int(round(thickness * height_px)))
    for a, b in SURE_BONES:
        if confidence[_K[a]] >= 1 and confidence[_K[b]] >= 1:
            cv2.line(out, tuple(np.rint(keypoints[_K[a]]).astype(int)),
                     tuple(np.rint(keypoints[_K[b]]).astype(int)), 1, t)
    return out > 0


def vacated_region(vertices: np.ndarray, faces: np.ndarray, moved_vertices: np.ndarray, fit: BodyFit,
                   limbs, rim_px: int = HOLE_RIM_PX) -> np.ndarray:
    """(H, W) bool: where moved limbs were - the person mesh's triangles (``vertices`` (V, 2)
    pixels, ``faces`` (F, 3)) of which a vertex moves over half a pixel in ``moved_vertices``,
    and the fitted body's ``limbs`` in the fitted pose, grown by ``rim_px`` as the background
    hole is."""
    size = fit.image_size
    shift = np.linalg.norm(np.asarray(moved_vertices, float) - vertices, axis=1) > 0.5
    region = _fill(np.asarray(vertices, float), faces[shift[faces].any(1)], size)
    region |= _limbs_area(fit.project(fit.vertices), limbs, size)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rim_px + 1,) * 2)
    return cv2.dilate(region.astype(np.uint8), disc) > 0


def _limb_distances(fit: BodyFit, database, limbs) -> dict[str, np.ndarray]:
    """Per limb, (N,) summed 3D distance of the :data:`DISTANCE_JOINTS` when that limb alone
    takes each database pose (distances of several limbs add up: a limb moves only its own
    joints)."""
    sel = [_K[n] for n in DISTANCE_JOINTS]
    base = database.joints(fit.lam, fit.rotvecs[0], fit.rotvecs[None])[0, sel]
    out = {}
    for limb in limbs:
        hybrid = np.repeat(fit.rotvecs[None], len(database), 0)
        for joint in LIMBS[limb][0]:
            hybrid[:, _J[joint]] = database.rotvecs[:, _J[joint]]
        kp = database.joints(fit.lam, fit.rotvecs[0], hybrid)[:, sel]
        out[limb] = np.linalg.norm(kp - base, axis=-1).sum(1)
    return out


def _limb_inside(kp_uv: np.ndarray, limb: str, mask: np.ndarray) -> bool:
    h, w = mask.shape
    near = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    names = {n for pair in LIMBS[limb][1].values() for n in pair}
    for n in names:
        x, y = np.rint(kp_uv[_K[n]]).astype(int)
        if not (0 <= x < w and 0 <= y < h and near[y, x]):
            return False
    return True


# -- per sample ------------------------------------------------------------------------

def choose_variation(prep: PreparedPerson, rng: np.random.Generator, database=None,
                     settings: AugmentSettings | None = None, vary_shape: bool = True,
                     vary_pose: bool = True) -> Variation:
    """Draw a shape offset and a nearby database pose for the person's free limbs."""
    s = settings or AugmentSettings()
    sp = shape_space()
    fit = prep.fit
    offset = np.zeros(sp.n_components)
    notes = []
    if vary_shape and s.shape_sigma > 0:
        k = min(s.shape_components, sp.n_components)
        d = rng.standard_normal(k)
        offset[:k] = s.shape_sigma * d / max(np.linalg.norm(d), 1e-9)
        z = fit.lam / sp.stdev + offset
        over = np.abs(z).max()
        if over > s.max_shape_sigma:      # stay inside the population
            offset = z * (s.max_shape_sigma / over) - fit.lam / sp.stdev
            notes.append(f"shape offset shortened to stay within {s.max_shape_sigma} sigma")
    rot = fit.rotvecs.copy()
    var = Variation(offset, rot, notes=notes)
    if not (vary_pose and database is not None and s.pose_radius_mm > 0):
        return var
    if not prep.free_limbs:
        var.notes.append("no free limb to move (" + "; ".join(f"{k}: {v}" for k, v in prep.limb_reasons.items()) + ")")
        return var
    radius = s.pose_radius_mm / 1000.0
    if not prep.pose_in_range:
        var.notes.append(f"no database pose within {s.pose_radius_mm:.0f} mm of the fitted pose")
        return var
    # which free limbs move: a random non-empty subset, tried in random order
    free = list(prep.free_limbs)
    subsets = [tuple(l for b, l in enumerate(free) if m >> b & 1) for m in range(1, 2 ** len(free))]
    w, h = fit.image_size
    tries, best = 0, None
    for si in rng.permutation(len(subsets)):
        limbs = subsets[si]
        dist = prep.pose_distances(limbs)
        cands = np.flatnonzero(dist <= radius)
        for c in rng.permutation(cands)[:3]:
            tries += 1
            new = fit.rotvecs.copy()
            for limb in limbs:
                for joint in LIMBS[limb][0]:
                    new[_J[joint]] = database.rotvecs[c, _J[joint]]
            posed = _pose(fit.coefficients, new, fit)
            moved = _moved_joints(limbs)
            motion = float(np.linalg.norm(posed.kp_uv[moved] - fit.keypoints_2d[moved], axis=1).mean() / fit.height_px)
            if motion < s.min_pose_move:
                continue
            if not ((posed.uv >= 1) & (posed.uv <= [w - 2, h - 2])).all():
                continue
            ov = limb_overlaps(posed.uv, posed.kp_uv, (w, h), fit.height_px)
            if any(ov[limb] > 0.04 for limb in limbs):
                continue
            if prep.others is not None and _crosses_others(posed.uv, limbs, prep.others, (w, h)):
                continue
            best = (int(c), new, limbs, float(dist[c]))
            break
        if best is not None or tries >= s.pose_tries:
            break
    if best is None:
        var.notes.append(f"none of {tries} nearby poses kept the moved limbs free, in the "
                         f"image, off other people and moving >= {s.min_pose_move:.0%} of the height")
        return var
    c, new, limbs, dist = best
    var.rotvecs = new
    var.moved_limbs = limbs
    var.pose_source = database.sources[c]
    var.pose_distance_mm = 1000.0 * dist
    return var


def _crosses_others(uv: np.ndarray, limbs, others: np.ndarray, size: tuple[int, int],
                    largest_share: float = 0.02) -> bool:
    """Whether the moved ``limbs`` of the posed body (projected vertices ``uv`` (V, 2)) lie
    over other people (``others`` (H, W) bool) by more than ``largest_share`` of their area:
    who is in front there is not known, and the others keep their pixels, so such a limb
    would vanish behind them with its labels."""
    area = _limbs_area(uv, limbs, size)
    return bool((area & others).sum() > largest_share * max(area.sum(), 1))


def _moved_joints(limbs) -> list[int]:
    return sorted({_K[n] for limb in limbs for pair in LIMBS[limb][1].values() for n in pair[1:]})


def synthesize(prep: PreparedPerson, variation: Variation, background: np.ndarray | None = None) -> Sample:
    """Render one variation of the prepared person. ``background`` (H, W, 3) uint8: a
    people-free image to put the person onto (default: the source with the person filled in).

    The person is a layer - colour and opacity - over a background that never moves: the
    pose step skins the person's mesh, the shape step moves the layer by the reshape tool's
    model-driven MLS warp, and the layer is laid over the background once at the end. So
    where a limb was, and what a slimmer body uncovers, shows the background, and the
    background's lines stay where they are."""
    fit = prep.fit
    sp = shape_space()
    image, mask = prep.image, prep.mask
    pose_map = None
    motion = 0.0
    posed_fit = fit
    if background is not None and background.shape != prep.image.shape:
        raise ValueError(f"background is {background.shape}, the image {prep.image.shape}")
    reshaped = bool(np.any(variation.shape_offset != 0))
    if not variation.moved_limbs and not reshaped and background is None:
        return Sample(image.copy(), mask.copy(), variation)
    bg = prep.background if background is None else background
    if variation.moved_limbs or background is not None or prep.fitted_silhouette is None:
        alpha = carried_alpha(prep.mask, prep.cover)
    else:
        # nothing leaves its place and the scene stays: the layer is everything the hole was
        # cut for, the mask and the fitted body (a fingertip the mask misses stays in view)
        region = prep.mask | prep.fitted_silhouette
        alpha = carried_alpha(region, cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    layer = image
    if variation.moved_limbs:
        posed = _pose(fit.coefficients, variation.rotvecs, fit)
        mesh = prep.mesh
        T = np.tile(np.c_[np.eye(2), np.zeros(2)], (len(mesh.bones), 1, 1))
        old, new = fit.keypoints_2d, posed.kp_uv
        depth_of = {}
        for limb in variation.moved_limbs:
            for bone, (a, b) in LIMBS[limb][1].items():
                T[mesh.bones.index(bone)] = bone_transform(old[_K[a]], old[_K[b]], new[_K[a]], new[_K[b]])
                depth_of[bone] = (posed.keypoints[_K[a], 2] + posed.keypoints[_K[b], 2]) / 2
        moved_v = mesh.deformed(T)
        # nearer the camera (larger Z in the root frame) is drawn in front
        z_torso = float(posed.keypoints[[_K["left_hip"], _K["right_hip"]], 2].mean())
        bone_depth = np.array([depth_of.get(b, z_torso) for b in mesh.bones])
        depth = -np.clip((mesh.weights @ bone_depth - z_torso) / 2.0, -0.9, 0.9)
        layer, alpha, mask = render_mesh(image, alpha, prep.mask, mesh.vertices, mesh.faces, moved_v, depth)
        src_v, faces = mesh.vertices, mesh.faces
        pose_map = lambda p: map_points(p, src_v, faces, moved_v)  # noqa: E731
        posed_fit = replace(fit, rotvecs=variation.rotvecs, vertices=posed.vertices,
                            keypoints_2d=posed.kp_uv)
        moved = _moved_joints(variation.moved_limbs)
        motion = float(np.linalg.norm(posed.kp_uv[moved] - old[moved], axis=1).mean() / fit.height_px)
        if not reshaped and background is None:
            # the rest of the person stays where it is: the scene changes only where the
            # moved limbs were (a face the mask left to someone in front of it keeps its pixels)
            left = vacated_region(src_v, faces, moved_v, fit, variation.moved_limbs)
            bg = np.where(left[..., None], bg, image)
            # ... and so does its label: the person's pixels that stay are theirs, where the
            # mesh, which simplifies the outline, misses some (strands of hair at 1080p)
            mask = mask | (prep.mask & ~left)
    warp_maps = None
    if reshaped:
        lam = fit.lam + variation.shape_offset * sp.stdev
        coeffs = sp.coefficients(lam)[0].numpy()
        # only the layer's motion is used: the background it would bend is not drawn
        warped = warp_person(layer, posed_fit, coeffs, mask)
        layer, warp_maps = warped.image, warped.maps
        alpha = cv2.remap(alpha, *warp_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mask = cv2.remap(mask.astype(np.uint8) * 255, *warp_maps, cv2.INTER_LINEAR) > 127
    a = alpha[..., None]
    image = np.clip(layer * a + bg * (1 - a) + 0.5, 0, 255).astype(np.uint8)
    if prep.others is not None and background is None:
        # the other people stay as they were, their labels too: this person passes behind
        # what is in view of them, and neither the warp nor the fill reaches them
        image[prep.others] = prep.image[prep.others]
        mask = mask & ~prep.others
    return Sample(image, mask, variation, pose_map, warp_maps, motion)
