"""Segmentation of a triangle mesh into parts: weld, then connected components.

Loaders split vertices along UV and normal seams, so a raw mesh's components are far too
many (a median of ~99 instead of ~10 on the shared models). We weld vertices that share a
position first, then label connected components over the welded triangles. Open meshes are
kept (unlike trimesh's ``split()`` default, which drops non-watertight pieces).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .shape import triangle_areas


def weld_vertices(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 0.0):
    """Merge vertices that share a position.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    tolerance : float
        Positions that quantise to the same grid cell of this size merge; 0 uses a cell of
        2**-20 of the mesh's extent, which merges the identical positions seams leave.

    Returns
    -------
    vertices : (k, 3) float   the unique positions
    faces : (m, 3) int        re-indexed
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 1.0
    # default grid: 2**-20 of the extent (about a micrometre per metre, finer than float32
    # glTF positions resolve), which also keeps the packed key below 2**62
    step = tolerance if tolerance > 0 else max(extent, 1e-12) * 2.0 ** -20
    keys = np.round(vertices / step).astype(np.int64)
    # hash rows into one int64 per vertex, then unique on that (much faster than axis=0)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if np.prod(span.astype(np.float64)) < 2 ** 62:
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    else:  # astronomically fine grids: fall back to a slower exact row sort
        _, flat = np.unique(keys, axis=0, return_inverse=True)
        flat = flat.reshape(-1)
    # quicksort-based grouping (np.unique's return_index would force a slower stable sort);
    # the representative of each group is deterministic for the same input
    order = np.argsort(flat)
    sorted_keys = flat[order]
    starts = np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]])
    group = np.cumsum(starts) - 1
    inverse = np.empty_like(group)
    inverse[order] = group
    first = order[starts]
    inverse = inverse.reshape(-1)
    return vertices[first], inverse[faces]


def split_into_parts(vertices: np.ndarray, faces: np.ndarray):
    """Weld, drop degenerate/non-finite triangles, and split into connected components.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    parts : list of (vertices (k, 3) float64, faces (j, 3) int64, face_ids (j,) int64, areas (j,))
        One entry per connected component, ordered by its first face in the input;
        ``face_ids`` index the input ``faces`` (to carry per-face attributes over);
        ``areas`` are the triangles' areas.
    dropped : int
        Number of input triangles dropped (non-finite vertex, repeated index, zero area).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0 or len(vertices) == 0:
        return [], len(faces)
    if faces.min() >= 0 and faces.max() < len(vertices) and np.isfinite(vertices).all():
        face_ids = np.arange(len(faces))  # the common case: skip the per-face checks
    else:
        in_range = (faces >= 0).all(axis=1) & (faces < len(vertices)).all(axis=1)
        finite_vertex = np.isfinite(vertices).all(axis=1)
        keep = in_range.copy()
        keep[in_range] &= finite_vertex[faces[in_range]].all(axis=1)
        face_ids = np.flatnonzero(keep)
        if len(face_ids) == 0:
            return [], len(faces)
    used_mask = np.zeros(len(vertices), dtype=bool)
    used_mask[faces[face_ids].ravel()] = True
    used = np.flatnonzero(used_mask)
    remap = np.cumsum(used_mask) - 1  # old vertex index -> index among used vertices
    welded_v, welded_f = weld_vertices(vertices[used], remap[faces[face_ids]])
    area2 = 2.0 * triangle_areas(welded_v, welded_f)
    scale = float(np.ptp(welded_v, axis=0).max()) or 1.0
    good = (
        (welded_f[:, 0] != welded_f[:, 1])
        & (welded_f[:, 1] != welded_f[:, 2])
        & (welded_f[:, 0] != welded_f[:, 2])
        & (area2 > (scale * 1e-12) ** 2)
    )
    welded_f, face_ids, face_area = welded_f[good], face_ids[good], 0.5 * area2[good]
    dropped = len(faces) - len(face_ids)
    if len(face_ids) == 0:
        return [], dropped

    n = len(welded_v)
    # drop vertices that only degenerate faces used
    used_mask = np.zeros(n, dtype=bool)
    used_mask[welded_f.ravel()] = True
    if not used_mask.all():
        remap = np.cumsum(used_mask) - 1
        welded_v, welded_f = welded_v[used_mask], remap[welded_f]
        n = len(welded_v)
    edges = np.concatenate([welded_f[:, [0, 1]], welded_f[:, [1, 2]]])
    graph = sp.coo_matrix((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    n_comp, vertex_label = connected_components(graph, directed=False)
    if n_comp == 1:
        return [(welded_v, welded_f, face_ids, face_area)], dropped
    face_label = vertex_label[welded_f[:, 0]]
    # order components by first appearance so part order follows the file
    _, first_face = np.unique(face_label, return_index=True)
    rank = np.empty(vertex_label.max() + 1, dtype=np.int64)
    rank[face_label[np.sort(first_face)]] = np.arange(len(first_face))
    face_label = rank[face_label]

    order = np.argsort(face_label, kind="stable")
    bounds = np.searchsorted(face_label[order], np.arange(len(first_face) + 1))
    parts = []
    for c in range(len(first_face)):
        sel = order[bounds[c]:bounds[c + 1]]
        f = welded_f[sel]
        verts, local = np.unique(f, return_inverse=True)
        parts.append((welded_v[verts], local.reshape(-1, 3).astype(np.int64), face_ids[sel], face_area[sel]))
    return parts, dropped
