"""Feature tracks on the person: KLT points between frames, attached to the fitted body.

A point tracked from one frame to the next (:func:`klt_step`) is attached to the model
vertex under it in the first frame (:func:`attach_features`); the fitter then asks that
vertex's projection to follow the point (the thesis's feature-track term, 4.3.2).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..body.fit import BodyFit
from ..body.model import body_model
from ..render.human import vertex_normals

__all__ = ["klt_step", "attach_features", "KLT_PARAMS"]

KLT_PARAMS = dict(winSize=(21, 21), maxLevel=3,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def klt_step(grey_prev: np.ndarray, grey: np.ndarray, mask_prev: np.ndarray | None,
             max_points: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """``(points in the previous frame, the same points in this one)`` (each (P, 2)): corners
    inside the person's previous mask (eroded) tracked by pyramidal Lucas-Kanade, kept when
    tracking back returns within a pixel. ``grey_*``: (H, W) uint8 frames."""
    mask8 = None if mask_prev is None else cv2.erode(mask_prev.astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    p0 = cv2.goodFeaturesToTrack(grey_prev, max_points, 0.01, 5, mask=mask8)
    if p0 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    p1, st, _ = cv2.calcOpticalFlowPyrLK(grey_prev, grey, p0, None, **KLT_PARAMS)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(grey, grey_prev, p1, None, **KLT_PARAMS)
    good = (st[:, 0] == 1) & (stb[:, 0] == 1) & (np.linalg.norm((pb - p0)[:, 0], axis=1) < 1.0)
    return p0[good, 0].astype(float), p1[good, 0].astype(float)


def attach_features(points: np.ndarray, fit: BodyFit, vertex_ids: np.ndarray | None = None,
                    max_px: float = 4.0):
    """Positions in ``vertex_ids`` (None: every vertex of the mesh, so the positions are
    vertex ids) of the front-facing fitted vertex under each point, and a mask of the points
    that found one within ``max_px``. Where parts overlap (a hand in front of the thigh) the
    point belongs to the nearest to the camera of the vertices within a couple of pixels of
    it, not merely the closest in the image."""
    if vertex_ids is None:
        vertex_ids = np.arange(len(fit.vertices))
    if len(points) == 0:
        return np.zeros(0, int), np.zeros(0, bool)
    normals = vertex_normals(fit.vertices, body_model().faces)[vertex_ids]
    front = normals @ (-np.asarray(fit.camera.R)[2]) > 0.2     # facing the camera
    uv = fit.project(fit.vertices[vertex_ids])
    cand = np.flatnonzero(front)
    if len(cand) == 0:
        return np.zeros(len(points), int), np.zeros(len(points), bool)
    k = min(16, len(cand))
    d, j = cKDTree(uv[cand]).query(points, k=k)
    d, j = d.reshape(len(points), k), j.reshape(len(points), k)
    depth = (fit.vertices[vertex_ids[cand]] @ np.asarray(fit.camera.R, float).T)[:, 2]   # away from the camera
    near = d <= d[:, :1] + 2.0
    best = np.argmin(np.where(near, depth[j], np.inf), axis=1)
    rows = np.arange(len(points))
    return cand[j[rows, best]], d[rows, best] <= max_px
