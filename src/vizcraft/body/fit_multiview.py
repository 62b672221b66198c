"""Fitting shape and pose to one frame seen by several calibrated cameras (thesis 4.3.2,
multi-view case: perspective projection, metric scale observable).

The body (PCA shape, 13 joint rotations, a world translation) is projected into every camera
(OpenCV pinhole, lens distortion applied to the model's points) and each view contributes the
same keypoint and silhouette terms as the monocular fitter (:class:`~vizcraft.body.fit.ViewTerms`).
The root is initialised by triangulating the hips and shoulders from the two most confident
views.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..geometry.camera import PinholeCamera, distort
from .detect import PersonObservation
from .fit import (
    FitSettings,
    HeldWithOutline,
    Outline,
    ViewTerms,
    add_body_priors,
    cached_poser,
    constraint_energy,
    held_shape_poser,
    robust_point_energy,
    run_stages,
    single_thread,
    tracked_vertex_set,
)
from .model import KEYPOINTS, POSE_JOINTS, body_model
from .shape_space import ShapeSpace, shape_space

__all__ = ["MultiViewFit", "fit_multiview", "triangulate", "keypoint_regressor"]

@dataclass
class MultiViewFit:
    """lam (M,), coefficients (K,), rotvecs (13, 3), translation (3,) metres (world, Y up);
    vertices (V, 3) and keypoints (23, 3) in the world."""
    lam: np.ndarray
    coefficients: np.ndarray
    rotvecs: np.ndarray
    translation: np.ndarray
    vertices: np.ndarray
    keypoints: np.ndarray
    losses: dict = field(default_factory=dict)
    seconds: float = 0.0


def keypoint_regressor(observations: list[PersonObservation | None]) -> str:
    """Which keypoints a multi-view fit to ``observations`` (per view; None where unseen)
    matches to them: "detector" (where mediapipe puts them,
    :func:`~vizcraft.body.detector_keypoints.detector_regressor`) when every view's come
    from mediapipe, else "coco" (Anny's). Mediapipe's keypoints are not Anny's anatomical
    joints; triangulated, the difference would go into the shape (the four-view benchmark's
    height 1.84 cm short, against 1.33)."""
    seen = [o for o in observations if o is not None]
    return "detector" if seen and all(o.source == "mediapipe" for o in seen) else "coco"


def triangulate(points_2d: list[np.ndarray], cameras: list[PinholeCamera]) -> np.ndarray:
    """Least-squares (DLT) 3D points (P, 3) from their pixels (P, 2) in two or more views."""
    rows = []
    P = [c.K @ np.c_[c.R, c.t] for c in cameras]
    pts = np.stack(points_2d)                                   # (V, P, 2)
    out = np.zeros((pts.shape[1], 3))
    for j in range(pts.shape[1]):
        rows = []
        for v, Pv in enumerate(P):
            x, y = pts[v, j]
            rows += [x * Pv[2] - Pv[0], y * Pv[2] - Pv[1]]
        _, _, vt = np.linalg.svd(np.array(rows))
        out[j] = vt[-1, :3] / vt[-1, 3]
    return out


def _project(points: torch.Tensor, cam: PinholeCamera) -> torch.Tensor:
    """Differentiable OpenCV projection of (N, 3) world points, with distortion."""
    R = torch.as_tensor(cam.R, dtype=points.dtype)
    t = torch.as_tensor(cam.t, dtype=points.dtype)
    pc = points @ R.T + t
    z = pc[:, 2:3].clamp_min(1e-6)
    x, y = pc[:, 0:1] / z, pc[:, 1:2] / z
    x, y = distort(x, y, cam.dist)
    K = cam.K
    return torch.cat([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], 1)


def fit_multiview(observations: list[PersonObservation | None], cameras: list[PinholeCamera],
                  settings: FitSettings | None = None, space: ShapeSpace | None = None,
                  init: MultiViewFit | None = None, shape: np.ndarray | None = None,
                  smooth_to: MultiViewFit | None = None, points: list | None = None,
                  constraints: list | None = None) -> MultiViewFit:
    """Fit one frame seen by ``cameras`` (``observations[v]`` None where view v saw nobody).

    ``init``: start from this fit (the previous frame); otherwise the root is placed from the
    triangulated hips and shoulders, with the PCA shape ``shape`` (M,) when given (a clip's
    known shape; keep it with ``settings.fit_shape = False``), else the mean shape.
    ``smooth_to``: a fit (the previous frame's) whose pose and place this one should stay
    near, weighted by ``settings.temporal_weight`` as in monocular tracking (translation in
    units of 10 cm). ``points``: per view, None or ``(k, uv)`` - positions in
    :func:`~vizcraft.body.fit.fit_vertex_ids` (k,) that must project to pixels ``uv`` (k, 2)
    in that view (KLT feature tracks, robust as in monocular tracking). ``constraints``: per
    view, None or ``(v, uv)``, the user's point tracks: mesh vertex ids (k,) of any of the
    model's vertices (weighted by ``settings.constraint_weight``, costed by
    :func:`~vizcraft.body.fit.constraint_energy` as in monocular tracking).
    """
    with single_thread():
        return _fit(observations, cameras, settings or FitSettings(), space or shape_space(), init, shape,
                    smooth_to, points, constraints)


def _fit(observations, cameras, s, sp, init, shape=None, smooth_to=None, points=None,
         constraints=None) -> MultiViewFit:
    t_start = time.perf_counter()
    bm = body_model()
    dt = torch.float64
    seen = [v for v, o in enumerate(observations) if o is not None]
    views = [(ViewTerms(observations[v], s), cameras[v]) for v in seen]
    if len(views) < 2:
        raise ValueError(f"multi-view fitting needs the person in at least two views ({len(views)} seen)")
    poser = cached_poser(s.n_silhouette_vertices, s.seed, sp, keypoint_regressor(observations))
    sigma = torch.as_tensor(sp.stdev, dtype=dt)
    if init is not None:
        z = torch.as_tensor(init.lam, dtype=dt) / sigma
        rot = torch.as_tensor(init.rotvecs, dtype=dt).clone()
        trans = torch.as_tensor(init.translation, dtype=dt).clone()
    else:
        z = (torch.zeros(sp.n_components, dtype=dt) if shape is None
             else torch.as_tensor(np.asarray(shape, float), dtype=dt) / sigma)
        rot = torch.zeros(len(POSE_JOINTS), 3, dtype=dt)
        # root from the triangulated hips and shoulders of the two most confident views
        ids = [KEYPOINTS.index(k) for k in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")]
        good = sorted(range(len(views)), key=lambda v: -float(views[v][0].conf[ids].sum()))[:2]
        X = triangulate([views[v][0].kp_obs.numpy()[ids] for v in good], [views[v][1] for v in good])
        left = (X[0] + X[2]) - (X[1] + X[3])
        rot[0, 1] = float(np.arctan2(-left[2], left[0]))        # the model's +X (its left) onto it
        with torch.no_grad():
            kp0 = poser(z[None], rot[None])["keypoints"][0].numpy()
        trans = torch.as_tensor(X[:2].mean(0) - kp0[ids[:2]].mean(0), dtype=dt)
    z.requires_grad_(True)
    rot.requires_grad_(True)
    trans.requires_grad_(True)
    if smooth_to is not None:
        prev_rot = torch.as_tensor(smooth_to.rotvecs, dtype=dt)
        prev_trans = torch.as_tensor(smooth_to.translation, dtype=dt)

    # feature tracks and the user's points: one vertex set over the views (posed alone
    # before the silhouette stage, after the outline's from it on); (view, slice of the set,
    # pixels, weight, robust scale: None for the user's points, whose cost is
    # constraint_energy's). Feature tracks hold positions in the sample, the user's
    # points any mesh vertex.
    tracks, ids, start = [], [], 0
    for per_view, weight, robust in ((points, s.point_weight, s.point_sigma),
                                     (constraints, s.constraint_weight, None)):
        for k, v in enumerate(seen):
            if per_view is not None and per_view[v] is not None and len(per_view[v][0]):
                held = np.asarray(per_view[v][0], np.int64)
                ids.append(poser.vertex_ids.numpy()[held] if per_view is points else held)
                tracks.append((k, slice(start, start + len(ids[-1])),
                               torch.as_tensor(np.asarray(per_view[v][1], float), dtype=dt), weight, robust,
                               "points" if per_view is points else "constraints"))
                start += len(ids[-1])
    held_set = tracked_vertex_set(poser, *ids)
    with_outline = HeldWithOutline(poser, held_set)

    posed = held_shape_poser(poser, z, sigma, s)
    with_mask = [v for v in views if v[0].use_sil]
    outline = Outline(poser, [(c.width, c.height) for _, c in with_mask], s.n_outline_vertices,
                      s.outline_every) if s.n_outline_vertices > 0 and with_mask else None

    def current_cameras():
        t = trans.detach().numpy().copy()
        return [(c, t) for _, c in with_mask]

    def energy(stage):
        outline_set, slices = outline.vertices(posed, stage, rot, current_cameras) \
            if stage >= 3 and outline else (None, [])
        # the vertices only for the silhouette stage (keypoints and feature tracks before it)
        if stage >= 3:
            extra, n_outline = with_outline(outline_set)
            out = posed(stage, rot, extra)
            verts = out["vertices"][0] + trans
        else:
            n_outline = 0
            out = posed(stage, rot, held_set, vertices=False)
            verts = None
        tracked = out["extra"][0, n_outline:] + trans if held_set is not None else None
        kps = out["keypoints"][0] + trans
        outline_of = {}
        for (view, cam), part in zip(with_mask, slices):
            if part is not None and outline_set is not None:
                outline_of[id(view)] = _project(out["extra"][0, part] + trans, cam)
        e = 0.0
        terms: dict = {}
        for view, cam in views:
            uv = _project(verts, cam) if stage >= 3 else None
            ev, tv = view.energy(_project(kps, cam), uv, stage, outline_of.get(id(view)))
            e = e + ev / len(views)
            for k, v in tv.items():
                terms[k] = terms.get(k, 0.0) + v / len(views)
        for k, part, target, weight, robust, name in tracks:
            view, cam = views[k]
            uv = _project(tracked[part], cam)
            e_pts = (robust_point_energy(uv, target, view.h_px, robust) if robust is not None
                     else constraint_energy(uv, target, view.h_px, s))
            e = e + weight * e_pts / len(views)
            terms[name] = terms.get(name, 0.0) + float(e_pts.detach()) / len(views)
        if smooth_to is not None:
            e_t = ((rot - prev_rot) ** 2).sum() + (((trans - prev_trans) / 0.1) ** 2).sum()
            e = e + s.temporal_weight * 0.01 * e_t
            terms["temporal"] = float(e_t.detach())
        e = add_body_priors(e, z, rot, s)
        terms["total"] = float(e.detach())
        return e, terms

    terms = run_stages(energy, rot, [trans], z, s, init is not None, {id(z): 3.0, id(trans): 0.3})
    with torch.no_grad():
        lam = (z * sigma).numpy().copy()
        coeffs = sp.coefficients(lam)[0].numpy()
        out = bm.forward(torch.as_tensor(coeffs)[None], rot.detach()[None])
        t = trans.detach().numpy().copy()
    return MultiViewFit(lam, coeffs, rot.detach().numpy().copy(), t, out["vertices"][0].numpy() + t,
                        out["keypoints"][0].numpy() + t, terms, time.perf_counter() - t_start)
