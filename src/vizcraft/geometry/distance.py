"""Exact point-to-triangle-mesh distances (point-cloud-utils' AABB tree), safely called."""

from __future__ import annotations

import numpy as np
import point_cloud_utils as pcu


def closest_points(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray):
    """Distances, closest points and face ids from ``points`` (n, 3) to a mesh.

    Returns
    -------
    distance : (n,) float64
    closest : (n, 3) float64
    face : (n,) int64

    pcu needs C-contiguous float64/int64 arrays and returns 0-d arrays for a single
    query point; this wrapper takes care of both and of empty inputs.
    """
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64).reshape(-1, 3))
    n = len(p)
    if n == 0 or len(f) == 0:
        return np.full(n, np.inf), np.zeros((n, 3)), np.full(n, -1, dtype=np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("faces index vertices that do not exist")
    if not (np.isfinite(p).all() and np.isfinite(v).all()):
        raise ValueError("non-finite coordinates")  # pcu crashes on them
    q = p if n > 1 else np.repeat(p, 2, axis=0)  # pcu returns scalars for one point
    d, fi, bc = pcu.closest_points_on_mesh(q, v, f)
    d, fi, bc = np.atleast_1d(np.asarray(d))[:n], np.atleast_1d(np.asarray(fi))[:n], np.atleast_2d(np.asarray(bc))[:n]
    with np.errstate(invalid="ignore"):  # NaN barycentrics are handled just below
        closest = np.asarray(pcu.interpolate_barycentric_coords(f, fi, bc, v)).reshape(-1, 3)
    bad = ~np.isfinite(closest).all(axis=1)
    if bad.any():
        # near-degenerate triangles can give NaN barycentrics: use the face's nearest corner
        corners = v[f[fi[bad]]]
        k = np.argmin(np.linalg.norm(corners - p[bad][:, None], axis=2), axis=1)
        closest[bad] = corners[np.arange(len(k)), k]
        d[bad] = np.linalg.norm(closest[bad] - p[bad], axis=1)
    return d.astype(np.float64), closest, fi.astype(np.int64)


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) distance from each point to the mesh (inf for an empty mesh)."""
    return closest_points(points, vertices, faces)[0]
