"""The body's outline in a view: which model vertices lie on its silhouette's boundary.

Both the fitter's silhouette term (those vertices must lie on the person's outline) and the
warp's outline controls (they move the outline) need them.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..render.human import vertex_normals
from .model import body_model

__all__ = ["contour_vertices", "farthest_points", "distance_to_outline", "outline_pixels"]


def outline_pixels(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the boundary pixels of the bool ``mask``, those with a neighbour (of
    their 8) outside it."""
    m8 = np.asarray(mask).astype(np.uint8)
    return (m8 - cv2.erode(m8, np.ones((3, 3), np.uint8))) > 0


def distance_to_outline(mask: np.ndarray, mask_size: int = 5) -> np.ndarray:
    """(H, W) float32 distance in pixels from every pixel to the nearest boundary pixel of the
    bool ``mask`` (:func:`outline_pixels`), on either side of the outline.
    ``mask_size``: OpenCV's distance-transform mask (3 is coarser and faster)."""
    return cv2.distanceTransform((~outline_pixels(mask)).astype(np.uint8), cv2.DIST_L2, mask_size)


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` points (N, 2) spread by farthest-point sampling, starting from the
    point farthest from the centroid (deterministic)."""
    p = np.asarray(points, float)
    k = min(k, len(p))
    if k <= 0:
        return np.zeros(0, np.int64)
    chosen = np.empty(k, np.int64)
    chosen[0] = int(np.argmax(((p - p.mean(0)) ** 2).sum(1)))
    x, y = p[:, 0].copy(), p[:, 1].copy()
    d = (x - x[chosen[0]]) ** 2 + (y - y[chosen[0]]) ** 2
    dx, dy = np.empty_like(d), np.empty_like(d)
    for i in range(1, k):
        c = int(np.argmax(d))
        chosen[i] = c
        # in place, coordinate by coordinate: ~5x faster than a fresh (N, 2) array per step
        np.subtract(x, x[c], out=dx)
        np.subtract(y, y[c], out=dy)
        dx *= dx
        dy *= dy
        dx += dy
        np.minimum(d, dx, out=d)
    return chosen


def contour_vertices(vertices: np.ndarray, camera, image_size, n: int = 150,
                     grazing: float = 0.15, silhouette: np.ndarray | None = None,
                     normals: np.ndarray | None = None) -> np.ndarray:
    """Ids of up to ``n`` visible vertices on the body's outline in this view.

    A vertex is on the outline when its normal is nearly perpendicular to the viewing ray
    (``|cos| < grazing``) and visible when no other part of the body lies in front of it (a
    z-buffer splatted from all vertices). The outline moves most when the body changes, so
    these controls make the warp follow it; hidden ones (an arm in front of the torso) are
    left out so they do not drag what covers them. Spread evenly in the image by
    farthest-point sampling.

    ``silhouette`` (H, W) bool, optional: the body's rendered silhouette in this view. Then a
    vertex is visible on the outline when it projects within 1.5 px of the silhouette's
    boundary - exact in the narrow gaps under the arms and between the thighs, where the
    splatted z-buffer lets the nearer part hide the other side's outline.
    ``normals`` (V, 3): the vertices' unit normals, when the caller has them
    (:func:`~vizcraft.render.human.vertex_normals`).
    """
    v = np.asarray(vertices, float)
    w, h = image_size
    uv = camera.project(v)
    cam_pts = v @ np.asarray(camera.R).T + (np.asarray(camera.t) if hasattr(camera, "t") else 0.0)
    depth = cam_pts[:, 2]
    if hasattr(camera, "K"):
        rays = cam_pts / np.maximum(np.linalg.norm(cam_pts, axis=1, keepdims=True), 1e-12)
    else:
        rays = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    normals = (vertex_normals(v, body_model().faces) if normals is None else normals) @ np.asarray(camera.R).T
    cos = (normals * rays).sum(1)
    ui = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if silhouette is not None:
        # within 3 px of the silhouette's box: a distance of up to 1.5 px is found there alike
        rows, cols = np.flatnonzero(silhouette.any(1)), np.flatnonzero(silhouette.any(0))
        if not len(rows):
            return np.zeros(0, np.int64)
        y0, x0 = max(0, rows[0] - 3), max(0, cols[0] - 3)
        y1, x1 = min(silhouette.shape[0], rows[-1] + 4), min(silhouette.shape[1], cols[-1] + 4)
        to_boundary = distance_to_outline(silhouette[y0:y1, x0:x1], mask_size=3)
        in_box = (ui[:, 0] >= x0) & (ui[:, 0] < x1) & (ui[:, 1] >= y0) & (ui[:, 1] < y1)
        on_outline = np.zeros(len(v), bool)
        on_outline[in_box] = to_boundary[ui[in_box, 1] - y0, ui[in_box, 0] - x0] <= 1.5
        cand = np.flatnonzero((np.abs(cos) < grazing) & on_outline & inside)
        return np.sort(cand[farthest_points(uv[cand], n)]) if len(cand) else cand
    zbuf = np.full((h, w), np.inf, np.float32)
    np.minimum.at(zbuf, (ui[:, 1], ui[:, 0]), depth.astype(np.float32))
    zbuf = cv2.erode(zbuf, np.ones((5, 5), np.uint8))     # fill gaps between splats
    size = np.ptp(v, axis=0).max()
    visible = depth <= zbuf[ui[:, 1], ui[:, 0]] + 0.02 * size
    cand = np.flatnonzero((np.abs(cos) < grazing) & visible & inside)
    if len(cand) == 0:
        return cand
    return np.sort(cand[farthest_points(uv[cand], n)])
