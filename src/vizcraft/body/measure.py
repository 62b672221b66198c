"""Body measurements in real units on any standing, Y-up mesh in metres (a tape measure's view).

* height: vertical extent; weight: closed-mesh volume x :data:`BODY_DENSITY`;
* chest, waist, hips: girth as a tape measure takes it - the perimeter of the convex hull of
  the torso's horizontal cross-section - at the fullest chest, the natural (narrowest) waist
  and the widest hips;
* leg: inseam, from the crotch (where the two leg loops of the section join) to the floor.

All cross-sections are cut at once (:func:`torso_sections`): every mesh edge is intersected with
every plane it spans, the section segments of each triangle link those points, and connected
components of that graph are the section loops. The torso loop of a plane is the largest loop
that straddles the body's midline, so arms and legs (separate loops) never count, even where a
hand hangs by the hips.

Example
-------
>>> import trimesh
>>> cyl = trimesh.creation.cylinder(radius=0.15, height=1.7, sections=128)
>>> cyl = cyl.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
>>> m = measure_mesh(cyl.vertices, cyl.faces)
>>> round(m["waist"], 1)   # 2 pi r in cm
94.2
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

from .attributes import DEFAULT

__all__ = ["BODY_DENSITY", "MEASURES", "TorsoSections", "torso_sections", "measure_mesh",
           "mesh_volume", "hull_perimeter", "load_body_mesh"]

BODY_DENSITY = 980.0   # kg/m^3, as Anny's anthropometry
# The measure_mesh keys of the mesh-measured body attributes (:mod:`vizcraft.body.attributes`).
MEASURES = tuple(a.key for a in DEFAULT.by_source("mesh"))

# Section planes span this fraction of the height, every STEP metres.
_LOW, _HIGH, _STEP = 0.25, 0.82, 0.004


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (m^3) of a closed triangle mesh by the divergence theorem."""
    v = np.asarray(vertices, float)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return float(abs(np.einsum("ij,ij->i", np.cross(a, b), c).sum() / 6.0))


def hull_perimeter(points_2d: np.ndarray) -> float:
    """Perimeter of the convex hull of (N, 2) points (a tape measure's girth)."""
    if len(points_2d) < 3:
        return float("nan")
    try:
        hull = ConvexHull(points_2d)
    except Exception:   # degenerate (collinear) section
        return float("nan")
    ring = points_2d[hull.vertices]
    return float(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1).sum())


@dataclass
class TorsoSections:
    """Horizontal sections of a body between 25 % and 82 % of its height.

    heights : (K,) plane heights (m, world Y).
    girth : (K,) hull perimeter of the torso loop (m); NaN where no loop straddles the midline.
    width : (K,) x extent of the torso loop (m).
    floor : lowest y of the mesh; height : vertical extent (m).
    """
    heights: np.ndarray
    girth: np.ndarray
    width: np.ndarray
    floor: float
    height: float


_EDGE_CACHE: dict = {}


def _unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges (E, 2) and each face's three edge ids (F, 3); cached per topology (the
    body model measures thousands of meshes with the same faces)."""
    key = hash(faces.tobytes())
    if key not in _EDGE_CACHE:
        if len(_EDGE_CACHE) > 8:
            _EDGE_CACHE.clear()
        _EDGE_CACHE[key] = _compute_unique_edges(faces)
    return _EDGE_CACHE[key]


def _compute_unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], 1).reshape(-1, 2)
    e.sort(axis=1)
    edges, inverse = np.unique(e, axis=0, return_inverse=True)
    return edges, inverse.reshape(-1, 3)


def torso_sections(vertices: np.ndarray, faces: np.ndarray, step: float = _STEP) -> TorsoSections:
    """Cut the mesh with horizontal planes and measure the torso loop of each (see module)."""
    v = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    y = v[:, 1]
    floor, top = float(y.min()), float(y.max())
    height = top - floor
    h0 = floor + _LOW * height
    n_planes = max(2, int(np.ceil((_HIGH - _LOW) * height / step)))
    heights = h0 + step * np.arange(n_planes)

    edges, face_edges = _unique_edges(faces)
    ya, yb = y[edges[:, 0]], y[edges[:, 1]]
    lo, hi = np.minimum(ya, yb), np.maximum(ya, yb)
    # Plane k cuts an edge when lo <= h_k < hi (half-open: a triangle is cut by 0 or 2 edges).
    k_lo = np.clip(np.ceil((lo - h0) / step), 0, n_planes).astype(np.int64)
    k_hi = np.clip(np.ceil((hi - h0) / step), 0, n_planes).astype(np.int64)
    count = np.maximum(k_hi - k_lo, 0)
    offset = np.concatenate([[0], np.cumsum(count)])
    n_nodes = int(offset[-1])
    if n_nodes == 0:
        nan = np.full(n_planes, np.nan)
        return TorsoSections(heights, nan, nan, floor, height)
    edge_of = np.repeat(np.arange(len(edges)), count)
    plane_of = k_lo[edge_of] + (np.arange(n_nodes) - offset[edge_of])
    a, b = v[edges[edge_of, 0]], v[edges[edge_of, 1]]
    t = (heights[plane_of] - a[:, 1]) / (b[:, 1] - a[:, 1])
    pts = (a + t[:, None] * (b - a))[:, [0, 2]]

    # Each cut triangle joins its two cut edges' points on that plane.
    fe_lo, fe_hi = k_lo[face_edges], k_hi[face_edges]        # (F, 3)
    seg_a, seg_b = [], []
    for i, j in ((0, 1), (1, 2), (0, 2)):
        ei, ej = face_edges[:, i], face_edges[:, j]
        start = np.maximum(fe_lo[:, i], fe_lo[:, j])
        n = np.maximum(np.minimum(fe_hi[:, i], fe_hi[:, j]) - start, 0)
        f_idx = np.repeat(np.arange(len(faces)), n)
        first = np.concatenate([[0], np.cumsum(n)])[:-1]
        k = start[f_idx] + (np.arange(int(n.sum())) - np.repeat(first, n))
        seg_a.append(offset[ei[f_idx]] + k - k_lo[ei[f_idx]])
        seg_b.append(offset[ej[f_idx]] + k - k_lo[ej[f_idx]])
    sa, sb = np.concatenate(seg_a), np.concatenate(seg_b)
    graph = coo_matrix((np.ones(len(sa)), (sa, sb)), shape=(n_nodes, n_nodes))
    n_comp, label = connected_components(graph, directed=False)

    comp_plane = np.zeros(n_comp, np.int64)
    comp_plane[label] = plane_of
    xmin = np.full(n_comp, np.inf)
    xmax = np.full(n_comp, -np.inf)
    zmin = np.full(n_comp, np.inf)
    zmax = np.full(n_comp, -np.inf)
    np.minimum.at(xmin, label, pts[:, 0])
    np.maximum.at(xmax, label, pts[:, 0])
    np.minimum.at(zmin, label, pts[:, 1])
    np.maximum.at(zmax, label, pts[:, 1])
    x_mid = 0.5 * (v[:, 0].min() + v[:, 0].max())
    straddles = (xmin < x_mid) & (xmax > x_mid)
    box_area = np.where(straddles, (xmax - xmin) * (zmax - zmin), -1.0)
    # The torso loop of each plane: the largest loop straddling the midline.
    order = np.lexsort((-box_area, comp_plane))
    first_of_plane = np.ones(len(order), bool)
    first_of_plane[1:] = comp_plane[order][1:] != comp_plane[order][:-1]
    best = order[first_of_plane]
    best = best[box_area[best] > 0]

    girth = np.full(n_planes, np.nan)
    width = np.full(n_planes, np.nan)
    node_order = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[node_order], np.arange(n_comp + 1))
    for c in best:
        members = node_order[starts[c]:starts[c + 1]]
        girth[comp_plane[c]] = hull_perimeter(pts[members])
        width[comp_plane[c]] = xmax[c] - xmin[c]
    return TorsoSections(heights, girth, width, floor, height)


def _landmarks(s: TorsoSections) -> dict[str, float]:
    """Crotch, hip, waist and chest heights and girths from the torso sections."""
    h, g, H = s.heights, s.girth, s.height
    rel = (h - s.floor) / H
    has = np.isfinite(g)
    out = {k: float("nan") for k in ("crotch_y", "hips_y", "hips", "waist_y", "waist",
                                       "chest_y", "chest")}
    # Crotch: the lowest plane from which a torso loop exists all the way up to 55 % height.
    upto = rel <= 0.55
    missing = np.flatnonzero(~has & upto)
    if len(missing) and missing[-1] + 1 < len(h):
        k_crotch = int(missing[-1] + 1)
        out["crotch_y"] = float(h[k_crotch])
    else:
        k_crotch = 0 if has[0] else int(np.argmax(has))
    # Hips: widest torso girth 3-15 % of the height above the crotch (right at the crotch the
    # hull spans both thighs, which is not where a tape measure goes).
    hip_band = has & (h >= h[k_crotch] + 0.03 * H) & (h <= h[k_crotch] + 0.15 * H)
    if hip_band.any():
        k = int(np.flatnonzero(hip_band)[np.argmax(g[hip_band])])
        out["hips_y"], out["hips"] = float(h[k]), float(g[k])
    # Armpit: the first plane above 62 % height where the torso loop widens suddenly (the
    # arms join it); the chest is measured below it.
    dw = np.diff(s.width, prepend=np.nan)
    jump = np.flatnonzero((rel > 0.62) & (np.nan_to_num(dw) > 0.03))
    armpit = h[jump[0]] - 0.01 if len(jump) else s.floor + 0.78 * H
    # Natural waist: the narrowest torso girth between the hips and the armpit.
    base = out["hips_y"] if np.isfinite(out["hips_y"]) else h[k_crotch]
    waist_band = has & (h >= base + 0.04 * H) & (h <= min(armpit, s.floor + 0.72 * H))
    if waist_band.any():
        k = int(np.flatnonzero(waist_band)[np.argmin(g[waist_band])])
        out["waist_y"], out["waist"] = float(h[k]), float(g[k])
    chest_band = has & (h > (out["waist_y"] if np.isfinite(out["waist_y"]) else base)) & (h <= armpit)
    if chest_band.any():
        k = int(np.flatnonzero(chest_band)[np.argmax(g[chest_band])])
        out["chest_y"], out["chest"] = float(h[k]), float(g[k])
    return out


def measure_mesh(vertices: np.ndarray, faces: np.ndarray, density: float = BODY_DENSITY) -> dict:
    """Measurements of a standing Y-up body mesh in metres.

    Parameters
    ----------
    vertices : (V, 3) float, metres, Y up, the person facing +Z (or -Z).
    faces : (F, 3) int triangles (closed surface for a meaningful weight).
    density : kg/m^3.

    Returns
    -------
    dict with ``height``, ``chest``, ``waist``, ``hips``, ``leg`` in cm, ``weight`` in kg,
    ``volume`` in m^3, and the landmark heights above the floor (``*_height``, cm). Girths the
    mesh does not have (no separate legs: no crotch) are NaN.
    """
    v = np.asarray(vertices, float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise ValueError(f"expected (V, 3) vertices, got {v.shape}")
    s = torso_sections(v, faces)
    lm = _landmarks(s)
    vol = mesh_volume(v, np.asarray(faces, np.int64))
    cm = 100.0
    out = {
        "height": s.height * cm,
        "weight": vol * density,
        "volume": vol,
        "chest": lm["chest"] * cm,
        "waist": lm["waist"] * cm,
        "hips": lm["hips"] * cm,
        "leg": (lm["crotch_y"] - s.floor) * cm,
    }
    for k in ("crotch", "hips", "waist", "chest"):
        out[f"{k}_height"] = (lm[f"{k}_y"] - s.floor) * cm
    return out


def load_body_mesh(path, up: str = "auto", units: str = "auto"):
    """(vertices (V, 3) metres Y-up, faces, notices) of a body mesh file: ``up`` "auto" takes
    the tallest axis, ``units`` "auto" reads by the height (m below 3, cm below 300, else mm),
    each guess said in ``notices``. ValueError naming the file when it holds no triangles."""
    notices = []
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds
        raise ValueError(f"{path}: cannot read the mesh ({e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles in the file")
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    ext = np.ptp(v, axis=0)
    if up == "auto":
        up = "xyz"[int(np.argmax(ext))]
        if up != "y":
            notices.append(f"{path}: the tallest axis is {up}; measuring with {up} as up (use --up y to override)")
    if up == "z":
        v = np.c_[v[:, 0], v[:, 2], -v[:, 1]]
    elif up == "x":
        v = np.c_[-v[:, 1], v[:, 0], v[:, 2]]
    height = np.ptp(v[:, 1])
    if units == "auto":
        units = "m" if height < 3 else "cm" if height < 300 else "mm"
        if units != "m":
            notices.append(f"{path}: {height:.0f} units tall; reading it in {units} (use --units to override)")
    v = v * {"m": 1.0, "cm": 0.01, "mm": 0.001}[units]
    return v, f, notices
