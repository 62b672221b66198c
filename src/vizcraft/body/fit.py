"""Fitting body shape and pose to a person in one image (thesis 4.3.2 and 4.6.2).

Scaled-orthographic camera, ``uv = s (X, -Y) + t`` for a posed Y-up body whose root rotation
carries its orientation. The energy, minimised with torch autograd (Adam, in stages):

* keypoints: Anny's regressed keypoints against the detector's (or the user's), robust
  (Geman-McClure) and weighted by confidence, in units of the person's pixel height;
* silhouette: projected vertices outside the mask (distance transform of the outside), the
  body's own outline vertices (those on its rendered silhouette's boundary, found again every
  few iterations) off the mask's outline, and mask boundary points far from every outline
  vertex - the thesis's closest-point silhouette term, both directions, on the outline itself
  (with any vertex standing in for the outline, the sparse vertex sample left the fitted
  silhouette 2-4 % of IoU short of the true pose's);
* priors: PCA shape coefficients in population standard deviations, joint rotations, and
  soft limits that keep knees and elbows from bending backwards.

The result, :class:`BodyFit`, carries everything the warp engine and the trackers need.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree

from ..geometry.camera import OrthoCamera, PinholeCamera, cropped_camera, resized_camera
from ..render.human import render_mask
from .detect import PersonObservation
from .detector_keypoints import detector_regressor
from .model import KEYPOINTS, POSE_JOINTS, body_model
from .outline import contour_vertices, distance_to_outline
from .posing import FastPoser
from .shape_space import ShapeSpace, shape_space
from .threads import single_thread

__all__ = ["FitSettings", "BodyFit", "fit_person", "fit_pose", "refit_poses", "fit_vertex_ids", "silhouette_of",
           "KEYPOINT_WEIGHTS"]

# Detector and model disagree most about hips and face points: trust them less.
KEYPOINT_WEIGHTS = {"nose": 0.5, "left_eye": 0.3, "right_eye": 0.3, "left_ear": 0.3,
                    "right_ear": 0.3, "left_hip": 0.6, "right_hip": 0.6,
                    "left_big_toe": 0.3, "right_big_toe": 0.3, "left_small_toe": 0.0,
                    "right_small_toe": 0.0, "left_heel": 0.4, "right_heel": 0.4}

_J = {name: i for i, name in enumerate(POSE_JOINTS)}
SCALE_STEP = 0.02     # temporal term: a frame-to-frame change of the camera scale, relative


@dataclass
class FitSettings:
    """Weights and schedule of :func:`fit_person` (defaults suit full-body photos)."""
    # camera and root; pose (wide basin); pose; pose, shape and silhouette
    iterations: tuple[int, int, int, int] = (50, 80, 60, 120)
    keypoint_sigma: float = 0.04       # robust scale, fraction of body height
    silhouette_weight: float = 20.0
    shape_prior: float = 0.002
    pose_prior: float = 0.002
    upright_prior: float = 0.001
    # the spine's twist about the vertical: hips and shoulders turn together unless the image
    # says otherwise (one view barely tells a turn of the hips from its mirror image)
    twist_prior: float = 0.02
    fit_shape: bool = True
    n_silhouette_vertices: int = 5000
    n_boundary_points: int = 500
    # silhouette: the body's own outline vertices (those on its rendered silhouette's
    # boundary) must lie on the person's outline; re-found every ``outline_every`` iterations
    # (0 vertices: the older term, the outline reached by any vertex)
    n_outline_vertices: int = 800
    outline_every: int = 10
    seed: int = 0
    temporal_weight: float = 2.0      # tracking: pull towards the previous frame's pose
    depth_weight: float = 0.5         # a given 3D pose: relative joint depths (per 10 cm)
    # tracking: feature tracks attached to model vertices (they tell a turn from its mirror
    # image, which the outline and keypoints of one view barely do; 1 -> 3 closed 0.67 -> 0.75
    # of the edit's gap on average over the 30-frame benchmark clip)
    point_weight: float = 3.0
    point_sigma: float = 0.04         # their robust scale, fraction of body height
    constraint_weight: float = 5.0    # tracking: the user's point tracks (constraints file)


@dataclass
class BodyFit:
    """A fitted body in an image.

    lam : (M,) PCA shape; coefficients : (K,) Anny blendshape coefficients; rotvecs (13, 3);
    camera : the scaled-orthographic camera (or, for a calibrated view, a PinholeCamera);
    vertices : (V, 3) posed body (Y up; root frame plus ``translation``);
    keypoints_2d : (23, 2) projected model keypoints; height_px : the observation's height;
    translation : (3,) the root's position in the camera's world (zero for monocular fits,
    whose root frame is the world).
    """
    lam: np.ndarray
    coefficients: np.ndarray
    rotvecs: np.ndarray
    camera: OrthoCamera
    vertices: np.ndarray
    keypoints_2d: np.ndarray
    image_size: tuple[int, int]
    height_px: float
    losses: dict = field(default_factory=dict)
    seconds: float = 0.0
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def project(self, points: np.ndarray) -> np.ndarray:
        return self.camera.project(points)

    def posed(self, coefficients: np.ndarray, vertex_ids: np.ndarray | None = None) -> np.ndarray:
        """Vertices (V, 3) of another shape in this fit's pose and place; with ``vertex_ids``
        (S,) only those (S, 3), computed alone (:meth:`BodyModel.posed_vertices`)."""
        bm = body_model()
        with torch.no_grad(), single_thread():     # one body: small ops, which threads only slow
            if vertex_ids is not None:
                v = bm.posed_vertices(torch.as_tensor(coefficients)[None], torch.as_tensor(self.rotvecs)[None],
                                      vertex_ids)
            else:
                v = bm.forward(torch.as_tensor(coefficients)[None], torch.as_tensor(self.rotvecs)[None])["vertices"]
        return v[0].numpy() + np.asarray(self.translation, float)

    def silhouette(self) -> np.ndarray:
        return silhouette_of(self.vertices, self.camera, self.image_size)

    def to_dict(self) -> dict:
        return {"lam": self.lam.tolist(), "coefficients": self.coefficients.tolist(),
                "rotvecs": self.rotvecs.tolist(), "camera": self.camera.to_dict(),
                "image_size": list(self.image_size), "height_px": self.height_px,
                "losses": self.losses, "seconds": self.seconds}


def silhouette_of(vertices: np.ndarray, camera, image_size) -> np.ndarray:
    """(H, W) bool silhouette of a mesh of the body topology under an orthographic camera
    (rendered with a very distant pinhole, < 0.1 px from orthographic) or a calibrated
    PinholeCamera."""
    w, h = image_size
    if isinstance(camera, PinholeCamera):
        if (camera.width, camera.height) != (int(w), int(h)):
            raise ValueError(f"silhouette_of: the camera is {camera.width}x{camera.height}, the image {w}x{h}")
        return render_mask(vertices, body_model().faces, camera)
    far = 1000.0
    # Image axes are (X, -Y): a camera on +Z looking at -Z; move it far away and zoom in.
    pin = PinholeCamera(np.array([[camera.scale * far, 0, camera.offset[0]],
                                  [0, camera.scale * far, camera.offset[1]], [0, 0, 1]]),
                        camera.R, np.array([0.0, 0.0, far]), int(w), int(h))
    return render_mask(vertices, body_model().faces, pin)


def _sample_grid(img: torch.Tensor, uv: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """Bilinear samples of ``img`` (1, 1, h, w) at pixels ``uv`` (N, 2) (the border's value
    outside)."""
    g = uv * torch.tensor([2.0 / (w - 1), 2.0 / (h - 1)], dtype=uv.dtype) - 1.0
    return torch.nn.functional.grid_sample(img, g[None, None], align_corners=True,
                                           padding_mode="border")[0, 0, 0]


def _charbonnier(d2: torch.Tensor, eps: float) -> torch.Tensor:
    """Smooth L1 of distances given squared (``sqrt(d^2 + eps^2) - eps``): a few pixels off
    still pull firmly, and the gradient stays finite at zero."""
    return torch.sqrt(d2 + eps ** 2) - eps


def robust_point_energy(uv: torch.Tensor, target: torch.Tensor, h_px: float, sigma: float) -> torch.Tensor:
    """Mean Geman-McClure cost of projected points ``uv`` (N, 2) against pixels ``target``
    (N, 2), distances in units of the person's pixel height ``h_px``, robust scale ``sigma``
    (the KLT feature tracks: a wrong track stops mattering)."""
    r2 = ((uv - target) ** 2).sum(-1) / h_px ** 2
    return (r2 / (r2 + sigma ** 2)).mean()


def constraint_energy(uv: torch.Tensor, target: torch.Tensor, h_px: float, s: FitSettings) -> torch.Tensor:
    """Mean cost of the user's point tracks: the model points ``uv`` (N, 2) against the
    user's pixels ``target`` (N, 2), as a smooth L1 of the distance in units of a quarter of
    the keypoints' robust scale (``s.keypoint_sigma``, a fraction of the person's pixel
    height ``h_px``), i.e. ~1 at 1 % of the height. Not redescending like the feature tracks'
    term: the user's points are exact, so a point far off must still pull. (A Geman-McClure
    well this narrow, at the weight the user's points get, threw a refit started at the
    optimum off it: Adam's first steps leave the well, the well's steep gradients have
    inflated Adam's step normalisation, and the limb then stays 20 px off.)"""
    d2 = ((uv - target) ** 2).sum(-1) / h_px ** 2
    return (_charbonnier(d2, 1.0 / h_px) / (0.25 * s.keypoint_sigma)).mean()


def tracked_vertex_set(poser: FastPoser, *vertex_ids) -> dict | None:
    """One :meth:`FastPoser.vertex_set` of the mesh vertices (arrays of ids, concatenated in
    order) that feature tracks or constraints hold, or None when there are none. It is posed
    as the poser's ``extra`` vertices in every stage: alone before the silhouette stage
    (skinning the whole sample costs more than the rest of such an iteration), after the
    outline's from then on (:class:`HeldWithOutline`)."""
    ids = [np.asarray(v, np.int64) for v in vertex_ids if len(v)]
    return poser.vertex_set(np.concatenate(ids)) if ids else None


class HeldWithOutline:
    """The outline's vertex set followed by the held one (:func:`tracked_vertex_set`), as
    one :meth:`FastPoser.vertex_set` to pose in one call from the silhouette stage on. The
    joined set is made again only when the outline's changes, so the poser's per-set cache
    keeps serving it."""

    def __init__(self, poser: FastPoser, held: dict | None):
        self.poser, self.held, self.of, self.joined = poser, held, None, None

    def __call__(self, outline: dict | None) -> tuple[dict | None, int]:
        """``(the set to pose, how many of its vertices are the outline's)``."""
        if self.held is None or outline is None:
            return (outline if self.held is None else self.held), (0 if outline is None else len(outline["ids"]))
        if self.of is not outline:
            self.of = outline
            self.joined = self.poser.vertex_set(torch.cat([outline["ids"], self.held["ids"]]))
        return self.joined, len(outline["ids"])


_POSERS: dict = {}


def cached_poser(n_vertices: int, seed: int, space: ShapeSpace, keypoints: str = "coco") -> FastPoser:
    """A cached poser of ``n_vertices`` random vertices (``seed``); ``keypoints``: "coco"
    (Anny's regressor) or "detector" (where mediapipe puts them, :mod:`.detector_keypoints`)."""
    key = (n_vertices, seed, space.key, id(space), keypoints)
    if key not in _POSERS:
        rng = np.random.default_rng(seed)
        ids = np.sort(rng.choice(body_model().n_vertices, min(n_vertices, body_model().n_vertices),
                                 replace=False))
        if len(_POSERS) >= 3:        # a few live side by side (the fitters' and the searches')
            _POSERS.pop(next(iter(_POSERS)))
        weights = detector_regressor() if keypoints == "detector" else None
        _POSERS[key] = FastPoser(ids, space, keypoint_weights=weights)
    return _POSERS[key]


RELINEARISE_EVERY = 10    # shape-fitting iterations between two linearisations of the skeleton


# fit_pose's held shapes: (poser, the shape's float64 bytes, its FastPoser.shape_state), the
# newest last. A live stream poses one held shape frame after frame, and its state (the rest
# skeleton's Procrustes per bone, the poser's 5,000 rest vertices, the keypoints' grouped
# moments) cost about as much as the frame's five pose iterations (benchmarks/live.py).
_HELD_STATES: list = []
HELD_STATES_KEPT = 2


def _held_state(poser: FastPoser, lam: torch.Tensor) -> dict:
    """The :meth:`FastPoser.shape_state` of PCA shape ``lam`` (M,), float64, without
    gradients: computed once per (poser, shape) and reused by :func:`fit_pose`."""
    key = lam.detach().numpy().tobytes()
    for entry in _HELD_STATES:
        if entry[0] is poser and entry[1] == key:
            return entry[2]
    with torch.no_grad():
        state = poser.shape_state(lam.detach()[None])
    # a new list, swapped in whole: another thread iterating over the old one is unaffected
    _HELD_STATES[:] = (_HELD_STATES + [(poser, key, state)])[-HELD_STATES_KEPT:]
    return state


def held_shape_poser(poser: FastPoser, z: torch.Tensor, sigma: torch.Tensor, s: FitSettings,
                     state: dict | None = None):
    """``pose(stage, rot)``: the poser's output for shape ``z * sigma`` in pose ``rot`` (13, 3),
    the shape's state computed once for the stages that hold the shape fixed (all but a
    shape-fitting stage 3), which saves most of the cost of an iteration (or given as
    ``state``, computed before for the same shape). While the shape is
    fitted, the rest skeleton's dependence on it is linearised every ``RELINEARISE_EVERY``
    iterations (:meth:`FastPoser.linear_skeleton`): the exact one (a Procrustes per bone,
    and its gradient) cost more than the rest of the iteration."""
    held = {"calls": 0} if state is None else {"calls": 0, "state": state}

    def pose(stage: int, rot: torch.Tensor, extra: dict | None = None, vertices: bool = True):
        if stage >= 3 and s.fit_shape:
            if held["calls"] % RELINEARISE_EVERY == 0:
                held["skeleton"] = poser.linear_skeleton(z * sigma)
            held["calls"] += 1
            state = poser.shape_state((z * sigma)[None], skeleton=held["skeleton"])
            return poser.pose(state, rot[None], extra=extra, vertices=vertices)
        if "state" not in held:
            with torch.no_grad():
                held["state"] = poser.shape_state((z * sigma)[None])
        return poser.pose(held["state"], rot[None], extra=extra, vertices=vertices)
    return pose


# The outline search renders the person's box at most this many pixels high: at 600 px a
# pixel is ~3 mm of a standing adult, finer than the mesh's ~1 cm vertex spacing, so a
# larger render finds the same outline vertices at more cost (a 1,500 px tall person in
# portrait 1080p: a search takes 19.8 ms instead of 27.1, its vertices a median 0 px and at
# the 95th percentile 4.6 px from the full render's; benchmarks/fit_renders.py)
OUTLINE_MAX_HEIGHT = 600


def _cropped_view(camera, points: np.ndarray, image_size, margin: int = 4,
                  max_height: int = OUTLINE_MAX_HEIGHT):
    """``(camera, (width, height))`` of the part of the image around the projected
    ``points`` (N, 3), a few pixels of margin kept (rendering only the person's box is what
    keeps the outline search cheap in large photos), resized to at most ``max_height``
    pixels high; None when they fall outside."""
    w, h = image_size
    uv = camera.project(points)
    x0, y0 = np.maximum(np.floor(uv.min(0)).astype(int) - margin, 0)
    x1, y1 = np.minimum(np.ceil(uv.max(0)).astype(int) + margin + 1, [w, h])
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    crop = cropped_camera(camera, x0, y0, x1 - x0, y1 - y0)
    f = min(1.0, max_height / (y1 - y0))
    if f < 1.0:
        small = resized_camera(crop, f)
        size = (max(8, int(round((x1 - x0) * f))), int(round((y1 - y0) * f)))
        if isinstance(small, PinholeCamera):
            small.width, small.height = size
        return small, size
    return crop, (int(x1 - x0), int(y1 - y0))


class Outline:
    """The fitted body's outline vertices in each view (:func:`~vizcraft.body.outline.
    contour_vertices` on its rendered silhouette), found again every ``every`` calls of
    :meth:`vertices` as the pose changes. ``image_sizes``: (width, height) per view."""

    def __init__(self, poser: FastPoser, image_sizes, n: int, every: int):
        self.poser, self.image_sizes, self.n, self.every = poser, list(image_sizes), n, max(1, every)
        self.calls, self.set, self.slices = 0, None, [None] * len(self.image_sizes)

    def vertices(self, posed, stage: int, rot: torch.Tensor, cameras):
        """``(vertex_set, slices)``: one :meth:`FastPoser.vertex_set` of every view's outline
        vertices (None: none found) and each view's slice of it (None where a view has fewer
        than 10). ``cameras()`` gives the current ``(camera, translation)`` of each view (an
        OrthoCamera or PinholeCamera, and the body's (3,) translation in its world)."""
        if self.calls % self.every == 0:
            with torch.no_grad():
                full = posed(stage, rot.detach(), extra=self.poser.all_vertices())["extra"][0].numpy()
            ids, self.slices, start = [], [], 0
            for size, (cam, translation) in zip(self.image_sizes, cameras()):
                placed = full + translation
                crop = _cropped_view(cam, placed, size)
                found = [] if crop is None else contour_vertices(
                    placed, *crop, self.n, silhouette=silhouette_of(placed, *crop))
                if len(found) < 10:
                    self.slices.append(None)
                    continue
                ids.append(found)
                self.slices.append(slice(start, start + len(found)))
                start += len(found)
            self.set = self.poser.vertex_set(np.concatenate(ids)) if ids else None
        self.calls += 1
        return self.set, self.slices


def fit_vertex_ids(settings: FitSettings | None = None, space: ShapeSpace | None = None) -> np.ndarray:
    """The model vertices the fitter evaluates (feature points must attach to these)."""
    s = settings or FitSettings()
    return cached_poser(s.n_silhouette_vertices, s.seed, space or shape_space()).vertex_ids.numpy()


def fit_person(obs: PersonObservation, settings: FitSettings | None = None,
               space: ShapeSpace | None = None, init: BodyFit | None = None,
               progress=None, points=None, smooth_to: BodyFit | None = None,
               constraints=None) -> BodyFit:
    """Fit shape, pose and camera to one observed person (see module docstring).

    ``init``: a previous fit to start from (tracking: skips the camera/root stage);
    ``progress(done, total)``: called every iteration; ``points``: ``(k, uv)`` - positions
    in :func:`fit_vertex_ids` (k,) that must project to pixels ``uv`` (k, 2) (KLT feature
    tracks); ``smooth_to``: a fit whose pose and camera this one should stay near (temporal
    smoothness); ``constraints``: ``(v, uv)``, the user's point tracks: mesh vertex ids
    (k,) of any of the model's vertices (the one under the user's point, not the nearest
    of the sample, which lies up to ~4 cm away), costed by :func:`constraint_energy` and
    weighted by ``settings.constraint_weight``.
    """
    with single_thread():
        return _fit_person(obs, settings, space, init, progress, points, smooth_to, constraints)


class ViewTerms:
    """The image terms of one view: robust keypoints and the two-way silhouette distance.

    Distances are in units of the person's pixel height in this view, so views of any size
    weigh alike. :meth:`energy` takes the projected keypoints (23, 2) and, from stage 3, the
    projected silhouette vertices (S, 2).
    """

    def __init__(self, obs: PersonObservation, s: FitSettings):
        dt = torch.float64
        self.s = s
        self.w, self.h = obs.image_size
        self.h_px = max(obs.height_px(), 10.0)
        self.conf = torch.as_tensor(obs.confidence, dtype=dt)
        weights = torch.tensor([KEYPOINT_WEIGHTS.get(k, 1.0) for k in KEYPOINTS], dtype=dt)
        self.kp_w = self.conf * weights
        self.kp_obs = torch.as_tensor(obs.keypoints, dtype=dt)
        self.use_sil = obs.mask is not None and obs.mask.any()
        if self.use_sil:
            outside = cv2.distanceTransform((~obs.mask).astype(np.uint8), cv2.DIST_L2, 5)
            self.dt_out = torch.as_tensor(outside / self.h_px, dtype=dt)[None, None]
            self.dt_edge = torch.as_tensor(distance_to_outline(obs.mask) / self.h_px, dtype=dt)[None, None]
            contours, _ = cv2.findContours(obs.mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_NONE)
            boundary = np.concatenate([c[:, 0, :] for c in contours]).astype(float)
            # where the image's edge cuts the person, the mask's contour runs along it: those
            # points are no outline of the body (which goes on beyond the edge) and would
            # squeeze it into the frame
            inside = ((boundary[:, 0] > 0) & (boundary[:, 0] < self.w - 1)
                      & (boundary[:, 1] > 0) & (boundary[:, 1] < self.h - 1))
            boundary = boundary[inside] if inside.sum() >= 10 else boundary
            if len(boundary) > s.n_boundary_points:
                boundary = boundary[np.linspace(0, len(boundary) - 1, s.n_boundary_points).astype(int)]
            self.boundary_np = boundary
            self.boundary = torch.as_tensor(boundary, dtype=dt)

    def energy(self, kp2: torch.Tensor, uv: torch.Tensor | None, stage: int,
               outline_uv: torch.Tensor | None = None):
        s, h_px = self.s, self.h_px
        r2 = ((kp2 - self.kp_obs) ** 2).sum(-1) / h_px ** 2
        # Wide robust scales first (nearly least squares: far-off limbs still pull), then the
        # robust one (a wrong detection stops mattering).
        sig2 = (s.keypoint_sigma * (7.5, 4.0, 1.25, 1.0)[stage]) ** 2
        e_kp = (self.kp_w * r2 / (r2 + sig2)).sum() / self.kp_w.sum().clamp_min(1e-9)
        e = e_kp
        terms = {"keypoints": float(e_kp.detach())}
        if stage >= 3 and self.use_sil and uv is not None:
            # Charbonnier (smooth L1) distances: a few pixels off still pull firmly.
            eps = 1.0 / h_px
            d_out = _sample_grid(self.dt_out, uv, self.w, self.h)
            e_out = _charbonnier(d_out ** 2, eps).mean()
            # each boundary point to its nearest projected (outline) vertex: the pairing from
            # a k-d tree (no gradient needed), the distance differentiable through the vertex
            reach = uv if outline_uv is None else outline_uv
            nearest = cKDTree(reach.detach().numpy()).query(self.boundary_np)[1]
            d2 = ((self.boundary - reach[torch.as_tensor(nearest)]) ** 2).sum(-1) / h_px ** 2
            e_cover = _charbonnier(d2, eps).mean()
            e = e + s.silhouette_weight * (e_out + e_cover)
            terms.update(outside=float(e_out.detach()), cover=float(e_cover.detach()))
            if outline_uv is not None:
                # the body's outline vertices on the person's outline (either side of it)
                d_edge = _sample_grid(self.dt_edge, outline_uv, self.w, self.h)
                e_edge = _charbonnier(d_edge ** 2, eps).mean()
                e = e + s.silhouette_weight * e_edge
                terms["edge"] = float(e_edge.detach())
        return e, terms


_KNEES_ELBOWS = [(_J["lowerleg01.L"], 1.0), (_J["lowerleg01.R"], 1.0),
                 (_J["lowerarm01.L"], -1.0), (_J["lowerarm01.R"], -1.0)]
_LIMIT_JOINTS = torch.tensor([j for j, _ in _KNEES_ELBOWS])
_LIMIT_SIGNS = torch.tensor([sign for _, sign in _KNEES_ELBOWS], dtype=torch.float64)


def _pose_prior_weights(s: FitSettings) -> torch.Tensor:
    """(13, 3) weights of the squared rotation components in the pose priors: every joint
    but the root, the neck five times over, the root's pitch and roll (upright) and the
    spine's twist (its y component)."""
    key = (s.pose_prior, s.upright_prior, s.twist_prior)
    if key not in _PRIOR_WEIGHTS:
        w = torch.full((len(POSE_JOINTS), 3), s.pose_prior, dtype=torch.float64)
        w[0] = 0.0
        w[_J["neck01"]] *= 5.0
        w[0, 0] = w[0, 2] = s.upright_prior
        w[_J["spine03"], 1] += s.twist_prior
        _PRIOR_WEIGHTS[key] = w
    return _PRIOR_WEIGHTS[key]


_PRIOR_WEIGHTS: dict = {}


def add_body_priors(e: torch.Tensor, z: torch.Tensor, rot: torch.Tensor, s: FitSettings) -> torch.Tensor:
    """``e`` plus the body priors: PCA shape in standard deviations, joint rotations (the
    neck more), an upright root (people mostly stand: a weak prior against pitching or
    rolling the whole body), little twist of the spine, and knees and elbows not bending the
    wrong way. One weighted sum of squares, not a term per joint: the fitter's graph (and so
    each iteration's backward pass) stays small."""
    e_shape = s.shape_prior * (z ** 2).mean()
    e_pose = (_pose_prior_weights(s) * rot ** 2).sum()
    # knees bend backwards (+x rotation), elbows forwards (-x): penalise the other way
    e_limit = (torch.relu(-_LIMIT_SIGNS * rot[_LIMIT_JOINTS, 0]) ** 2).sum()
    return e + e_shape + e_pose + 0.05 * e_limit


def run_stages(energy, rot: torch.Tensor, placement: list, z: torch.Tensor, s: FitSettings,
               initialised: bool, lr_scale: dict, progress=None) -> dict:
    """The fitter's schedule: Adam with a cosine learning rate, stage by stage.

    Stage 0 moves only the root rotation and the ``placement`` parameters (camera or world
    translation); stages 1-2 all joints; stage 3 also the shape ``z`` (when ``s.fit_shape``).
    ``initialised`` (from a previous fit) skips stage 0. ``lr_scale``: per-parameter (by id)
    learning-rate factors. ``energy(stage)`` returns ``(e, terms)``; the last terms are
    returned.
    """
    base = [rot] + placement
    stages = [(base, 0.03, s.iterations[0]), (base, 0.03, s.iterations[1]),
              (base, 0.015, s.iterations[2]), (base + ([z] if s.fit_shape else []), 0.015, s.iterations[3])]
    if initialised:
        stages = stages[1:]
    total, done, terms = sum(n for _, _, n in stages), 0, {}
    for stage_i, (params, lr, n_it) in enumerate(stages, start=1 if initialised else 0):
        if n_it <= 0:
            continue
        opt = torch.optim.Adam([{"params": [p], "lr": lr * lr_scale.get(id(p), 1.0)} for p in params], fused=True)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, n_it, eta_min=lr * 0.1)
        for _ in range(n_it):
            opt.zero_grad()
            e, terms = energy(stage_i)
            e.backward()
            if stage_i == 0:        # the first stage turns the root and places the body only
                rot.grad[..., 1:, :] = 0     # (13, 3), or a batch's (B, 13, 3)
            opt.step()
            sched.step()
            done += 1
            if progress:
                progress(done, total)
    return terms


def _ortho_camera(log_s: torch.Tensor, off_n: torch.Tensor, h_px: float) -> OrthoCamera:
    """The camera of the fitter's parameters: log scale and offset in person heights."""
    return OrthoCamera(float(torch.exp(log_s.detach())), (off_n.detach() * h_px).numpy().copy())


def _fitted_bodies(sp: ShapeSpace, lam: np.ndarray, rot: torch.Tensor, cameras, image_sizes, heights,
                   terms, seconds: float) -> list[BodyFit]:
    """:class:`BodyFit` s of shape ``lam`` in poses ``rot`` (B, 13, 3) seen by ``cameras``
    (B,): the whole mesh posed once for the batch."""
    with torch.no_grad():
        coeffs = sp.coefficients(lam)[0].numpy()
        out = body_model().forward(torch.as_tensor(coeffs)[None].expand(len(cameras), -1), rot.detach())
    return [BodyFit(lam, coeffs, rot[b].detach().numpy().copy(), cam, out["vertices"][b].numpy(),
                    cam.project(out["keypoints"][b].numpy()), size, h, t, seconds)
            for b, (cam, size, h, t) in enumerate(zip(cameras, image_sizes, heights, terms))]


_FLIP = torch.tensor([1.0, -1.0], dtype=torch.float64)     # model Y up -> image y down


class FrameTerms:
    """One monocular frame's energy from the posed body: the view's image terms
    (:class:`ViewTerms`), the given 3D joints' depths, the feature tracks (``points``), the
    user's point tracks (``constraints``) and the temporal term (``smooth_to``), as
    :func:`fit_person` takes them. :func:`refit_poses` sums one per frame of a batch."""

    def __init__(self, obs: PersonObservation, s: FitSettings, points=None, smooth_to: BodyFit | None = None,
                 constraints=None, view: ViewTerms | None = None):
        dt = torch.float64
        self.s, self.view = s, view or ViewTerms(obs, s)
        self.h_px = self.view.h_px
        self.points = self.constraints = self.depth = self.prev = None
        if points is not None:
            self.points = (torch.as_tensor(np.asarray(points[0], np.int64)),
                           torch.as_tensor(np.asarray(points[1], float), dtype=dt))
        if constraints is not None and len(constraints[0]):
            self.constraints = (torch.as_tensor(np.asarray(constraints[0], np.int64)),
                                torch.as_tensor(np.asarray(constraints[1], float), dtype=dt))
        if obs.joints_3d is not None:
            # given 3D joints: their depths relative to the hips (camera z away -> model -Z)
            j3 = np.asarray(obs.joints_3d, float)
            hips = [KEYPOINTS.index("left_hip"), KEYPOINTS.index("right_hip")]
            known = np.isfinite(j3).all(1)
            if known[hips].all() and known.sum() >= 4:
                rel = -(j3[:, 2] - j3[hips, 2].mean())
                self.depth = (torch.as_tensor(np.where(known, rel, 0.0), dtype=dt),
                              torch.as_tensor(known, dtype=dt), hips)
        if smooth_to is not None:
            self.prev = (torch.as_tensor(smooth_to.rotvecs, dtype=dt),
                         torch.tensor(np.log(smooth_to.camera.scale), dtype=dt),
                         torch.as_tensor(smooth_to.camera.offset, dtype=dt))

    def held_vertex_ids(self, poser: FastPoser) -> list:
        """The mesh vertex ids the tracks hold, feature tracks first (posed as ``tracked``)."""
        return ([poser.vertex_ids[self.points[0]]] if self.points is not None else []) + \
            ([self.constraints[0]] if self.constraints is not None else [])

    def energy(self, stage: int, keypoints: torch.Tensor, vertices: torch.Tensor | None,
               outline: torch.Tensor | None, tracked: torch.Tensor | None, log_s: torch.Tensor,
               off_n: torch.Tensor, rot: torch.Tensor):
        """``(energy, terms)`` of posed ``keypoints`` (23, 3), the sample's ``vertices`` (S, 3)
        (from stage 3; None before), the ``outline`` vertices (n, 3) or None, and the
        ``tracked`` vertices (:meth:`held_vertex_ids`, posed alike) or None, for the camera
        ``log_s`` (log scale) and ``off_n`` (2,) (offset in person heights), pose ``rot``
        (13, 3). Without the body priors (:func:`add_body_priors`)."""
        s, h_px = self.s, self.h_px
        off = off_n * h_px
        scale = torch.exp(log_s)
        flipped = scale * _FLIP

        def project(points):            # model (X, Y) -> image (x, -y), scaled and offset
            return torch.addcmul(off, points[:, :2], flipped)

        kp2 = project(keypoints)
        uv = project(vertices) if vertices is not None else None
        uv_outline = project(outline) if outline is not None else None
        e, terms = self.view.energy(kp2, uv, stage, uv_outline)
        if self.depth is not None:
            target, known, hips = self.depth
            kz = keypoints[:, 2]
            r = (kz - kz[hips].mean() - target) / 0.1
            e_d = (known * r * r).sum() / known.sum()
            e = e + s.depth_weight * e_d
            terms["depth"] = float(e_d.detach())
        n_pts = len(self.points[0]) if self.points is not None else 0
        if n_pts:
            uvp = project(tracked[:n_pts])
            e_pts = robust_point_energy(uvp, self.points[1], h_px, s.point_sigma)
            e = e + s.point_weight * e_pts
            terms["points"] = float(e_pts.detach())
        if self.constraints is not None:
            uvc = project(tracked[n_pts:])
            e_c = constraint_energy(uvc, self.constraints[1], h_px, s)
            e = e + s.constraint_weight * e_c
            terms["constraints"] = float(e_c.detach())
        if self.prev is not None:
            prev_rot, prev_log_s, prev_off = self.prev
            # the scale in steps of 2 %: a person's distance changes slowly, and a free scale
            # trades off against the body's size and the limbs' poses frame by frame
            e_t = ((rot - prev_rot) ** 2).sum() + ((log_s - prev_log_s) / SCALE_STEP) ** 2 \
                + (((off - prev_off) / h_px) ** 2).sum()
            e = e + s.temporal_weight * 0.01 * e_t
            terms["temporal"] = float(e_t.detach())
        return e, terms


def refit_poses(observations, fits, settings: FitSettings, constraints=None,
                space: ShapeSpace | None = None) -> list[BodyFit]:
    """Each of ``fits``' pose and camera refined against its observation, their one shape
    held: what ``[fit_person(o, settings, init=f, constraints=c) for ...]`` gives, up to
    round-off, in one optimisation over the batch. The frames are posed together (one
    skeleton and skinning pass for all of them) and their energies summed; Adam's steps are
    per element, so each frame takes the steps it would alone.

    ``observations`` and ``fits`` (B,): one per frame, the fits sharing one shape;
    ``settings.fit_shape`` must be False (a shared shape is not refitted per frame);
    ``constraints``: None or (B,) of ``(vertex ids, uv)`` or None, as :func:`fit_person`'s.
    The tracker refits its shape frames this way once the clip's shape is settled.
    """
    if settings.fit_shape:
        raise ValueError("refit_poses holds the shape: settings.fit_shape must be False")
    if len(observations) != len(fits):
        raise ValueError(f"{len(observations)} observations for {len(fits)} fits")
    if constraints is not None and len(constraints) != len(fits):
        raise ValueError(f"{len(constraints)} constraint sets for {len(fits)} fits")
    if not fits:
        return []
    lam = np.asarray(fits[0].lam, float)
    if any(not np.array_equal(np.asarray(f.lam, float), lam) for f in fits):
        raise ValueError("refit_poses: the fits do not share one shape")
    with single_thread():
        return _refit_poses(observations, fits, settings, constraints or [None] * len(fits), space)


def _refit_poses(observations, fits, s: FitSettings, constraints, space) -> list[BodyFit]:
    t_start = time.perf_counter()
    sp = space or shape_space()
    dt = torch.float64
    poser = cached_poser(s.n_silhouette_vertices, s.seed, sp)
    frames = [FrameTerms(o, s, constraints=c) for o, c in zip(observations, constraints)]
    sigma = torch.as_tensor(sp.stdev, dtype=dt)
    z = torch.as_tensor(fits[0].lam, dtype=dt) / sigma     # as fit_person holds it, bit for bit
    with torch.no_grad():
        state = poser.shape_state((z * sigma)[None])
    rot = torch.stack([torch.as_tensor(f.rotvecs, dtype=dt) for f in fits]).requires_grad_(True)
    log_s = torch.tensor([np.log(f.camera.scale) for f in fits], dtype=dt).requires_grad_(True)
    off_n = torch.stack([torch.as_tensor(f.camera.offset, dtype=dt) / fr.h_px
                         for f, fr in zip(fits, frames)]).requires_grad_(True)

    def posed_one(stage, r, extra=None, vertices=True):     # one frame, for its outline search
        return poser.pose(state, r[None], extra=extra, vertices=vertices)

    def camera_of(b: int):
        return lambda: [(_ortho_camera(log_s[b], off_n[b], frames[b].h_px), 0.0)]

    outlines = [Outline(poser, [o.image_size], s.n_outline_vertices, s.outline_every)
                if s.n_outline_vertices > 0 and fr.view.use_sil else None for o, fr in zip(observations, frames)]
    held = [np.concatenate([np.asarray(v, np.int64) for v in fr.held_vertex_ids(poser)] or [np.zeros(0, np.int64)])
            for fr in frames]
    joined = {"of": None}

    def union(outline_sets):
        """One vertex set of every frame's outline and held vertices, and where each frame's
        lie in it (made again only when an outline changes)."""
        if joined["of"] is None or any(a is not b for a, b in zip(joined["of"], outline_sets)):
            ids = [np.concatenate([o["ids"].numpy() if o is not None else np.zeros(0, np.int64), h])
                   for o, h in zip(outline_sets, held)]
            every = np.unique(np.concatenate(ids))
            joined.update(of=list(outline_sets), set=poser.vertex_set(every) if len(every) else None,
                          where=[torch.as_tensor(np.searchsorted(every, i)) for i in ids],
                          n_outline=[0 if o is None else len(o["ids"]) for o in outline_sets])
        return joined["set"], joined["where"], joined["n_outline"]

    def energy(stage: int):
        if stage >= 3:
            sets = [o.vertices(posed_one, stage, rot[b], camera_of(b))[0] if o else None
                    for b, o in enumerate(outlines)]
        else:
            sets = [None] * len(frames)
        extra, where, n_outline = union(sets)
        out = poser.pose(state, rot, extra=extra, vertices=stage >= 3)
        total, terms = 0.0, []
        for b, fr in enumerate(frames):
            mine = out["extra"][b, where[b]] if extra is not None else None
            n = n_outline[b]
            e, t = fr.energy(stage, out["keypoints"][b], out["vertices"][b] if stage >= 3 else None,
                             mine[:n] if n else None, mine[n:] if len(held[b]) else None,
                             log_s[b], off_n[b], rot[b])
            e = add_body_priors(e, z, rot[b], s)
            t["total"] = float(e.detach())
            total, terms = total + e, terms + [t]
        return total, terms

    terms = run_stages(energy, rot, [log_s, off_n], z, s, True, {id(off_n): 0.1})
    return _fitted_bodies(sp, (z * sigma).numpy().copy(), rot,
                          [_ortho_camera(log_s[b], off_n[b], fr.h_px) for b, fr in enumerate(frames)],
                          [o.image_size for o in observations], [fr.h_px for fr in frames],
                          terms or [{}] * len(frames), (time.perf_counter() - t_start) / len(fits))


def fit_pose(obs: PersonObservation, lam: np.ndarray, rotvecs: np.ndarray, camera: OrthoCamera,
             settings: FitSettings | None = None, space: ShapeSpace | None = None
             ) -> tuple[np.ndarray, OrthoCamera, dict]:
    """Pose and camera of the held shape ``lam`` (M,) refined against ``obs``, starting from
    ``rotvecs`` (13, 3) and ``camera``: :func:`fit_person` with ``init`` and the shape held
    (stages 1-3 of ``settings.iterations``), without building the posed mesh of a
    :class:`BodyFit` (a full-mesh forward pass, as long as the few iterations a video frame
    needs); the held shape's posing state is kept between calls for the same ``lam``. The
    live mirror's per-frame step. Returns ``(rotvecs (13, 3), camera, terms)``."""
    s = settings or FitSettings(fit_shape=False)
    if s.fit_shape:
        raise ValueError("fit_pose holds the shape: settings.fit_shape must be False")
    with single_thread():
        sp = space or shape_space()
        dt = torch.float64
        view = ViewTerms(obs, s)
        h_px = view.h_px
        poser = cached_poser(s.n_silhouette_vertices, s.seed, sp)
        sigma = torch.as_tensor(sp.stdev, dtype=dt)
        z = torch.as_tensor(lam, dtype=dt) / sigma
        rot = torch.as_tensor(np.asarray(rotvecs, float), dtype=dt).clone().requires_grad_(True)
        log_s = torch.tensor(np.log(camera.scale), dtype=dt).requires_grad_(True)
        off_n = (torch.as_tensor(np.asarray(camera.offset, float), dtype=dt) / h_px).requires_grad_(True)
        frame = FrameTerms(obs, s, view=view)
        posed = held_shape_poser(poser, z, sigma, s, _held_state(poser, z * sigma))

        def energy(stage: int):
            out = posed(stage, rot, None, vertices=stage >= 3 and view.use_sil)
            e, terms = frame.energy(stage, out["keypoints"][0], out["vertices"][0] if "vertices" in out else None,
                                    None, None, log_s, off_n, rot)
            e = add_body_priors(e, z, rot, s)
            terms["total"] = float(e.detach())
            return e, terms

        terms = run_stages(energy, rot, [log_s, off_n], z, s, True, {id(off_n): 0.1})
        return rot.detach().numpy().copy(), _ortho_camera(log_s, off_n, h_px), terms


def _fit_person(obs, settings, space, init, progress, points=None, smooth_to=None, constraints=None) -> BodyFit:
    t_start = time.perf_counter()
    s = settings or FitSettings()
    sp = space or shape_space()
    dt = torch.float64
    w, h = obs.image_size
    h_px = max(obs.height_px(), 10.0)

    view = ViewTerms(obs, s)
    conf = view.conf
    poser = cached_poser(s.n_silhouette_vertices, s.seed, sp)

    # -- parameters: shape in standard deviations, pose, camera (log scale, offset) -------
    sigma = torch.as_tensor(sp.stdev, dtype=dt)
    if init is not None:
        z = torch.as_tensor(init.lam, dtype=dt) / sigma
        rot = torch.as_tensor(init.rotvecs, dtype=dt).clone()
        log_s = torch.tensor(np.log(init.camera.scale), dtype=dt)
        off_n = torch.as_tensor(init.camera.offset, dtype=dt).clone() / h_px
    else:
        z = torch.zeros(sp.n_components, dtype=dt)
        rot = torch.zeros(len(POSE_JOINTS), 3, dtype=dt)
        # Facing: the person's left shoulder on the image's right means facing the camera.
        ls, rs = KEYPOINTS.index("left_shoulder"), KEYPOINTS.index("right_shoulder")
        if conf[ls] > 0.3 and conf[rs] > 0.3 and obs.keypoints[ls, 0] < obs.keypoints[rs, 0]:
            rot[0, 1] = np.pi
        with torch.no_grad():
            v0 = poser(z[None] * sigma, rot[None])["vertices"][0]
        model_h = float(v0[:, 1].max() - v0[:, 1].min())
        scale0 = h_px / model_h
        x, y, bw, bh = obs.box
        centre = torch.tensor([x + bw / 2, y + bh / 2], dtype=dt)
        model_c = torch.stack([(v0[:, 0].max() + v0[:, 0].min()) / 2, -(v0[:, 1].max() + v0[:, 1].min()) / 2])
        log_s = torch.tensor(np.log(scale0), dtype=dt)
        off_n = (centre - scale0 * model_c) / h_px
    z.requires_grad_(True)
    rot.requires_grad_(True)
    log_s.requires_grad_(True)
    # the image offset is optimised in units of the person's height (steps of ~1 px)
    off_n.requires_grad_(True)

    frame = FrameTerms(obs, s, points, smooth_to, constraints, view=view)
    posed = held_shape_poser(poser, z, sigma, s)
    outline = Outline(poser, [(w, h)], s.n_outline_vertices, s.outline_every) \
        if s.n_outline_vertices > 0 and view.use_sil else None

    def current_camera():
        return [(_ortho_camera(log_s, off_n, h_px), 0.0)]

    held_set = tracked_vertex_set(poser, *frame.held_vertex_ids(poser))
    with_outline = HeldWithOutline(poser, held_set)

    def energy(stage: int):
        if stage >= 3:
            extra, n_outline = with_outline(outline.vertices(posed, stage, rot, current_camera)[0]
                                            if outline else None)
            out = posed(stage, rot, extra)
        else:
            n_outline = 0
            out = posed(stage, rot, held_set, vertices=False)
        e, terms = frame.energy(stage, out["keypoints"][0], out["vertices"][0] if stage >= 3 else None,
                                out["extra"][0, :n_outline] if n_outline else None,
                                out["extra"][0, n_outline:] if held_set is not None else None, log_s, off_n, rot)
        e = add_body_priors(e, z, rot, s)
        terms["total"] = float(e.detach())
        return e, terms

    terms = run_stages(energy, rot, [log_s, off_n], z, s, init is not None,
                       {id(z): 3.0, id(off_n): 0.1}, progress)

    return _fitted_bodies(sp, (z * sigma).detach().numpy().copy(), rot[None], [_ortho_camera(log_s, off_n, h_px)],
                          [(w, h)], [h_px], [terms], time.perf_counter() - t_start)[0]
