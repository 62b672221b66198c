"""Contacts between the parts of a shape (thesis section 2.2.4, spec "Analysis" 3).

For every pair of parts whose surfaces come within ``near`` metres we store the minimum
surface distance and the contact points, so each tool applies its own threshold (blend:
0.1 % of the bounding-box diagonal; materials: 0.01 %).

Distances are measured from one part's samples to the other part's *triangles*: comparing
samples with samples overestimates gaps by up to the sample spacing, which misses about
half of the real contacts at practical sample counts. Candidates come from one k-d tree over
all samples; the vertices of parts whose boxes overlap join them (a rod's end resting on a
face is exact at its vertices, however the samples fell); exact point-to-triangle distances
come from point-cloud-utils' AABB tree, built only over the triangles near the queries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from ..geometry.distance import closest_points
from ..geometry.sampling import PartSamples
from ..parallel import fork_map

COVERAGE = 1.5  # a surface point lies within COVERAGE * spacing of some sample


@dataclass
class Contacts:
    """Per-pair minimum distances and contact points.

    Attributes
    ----------
    pairs : (K, 2) int64       part indices ``i < j``
    distance : (K,) float64    minimum surface distance of the pair, metres
    point_offsets : (K + 1,)   contact points of pair ``k`` are ``point_offsets[k]:[k+1]``
    points : (Q, 3) float64    surface points (samples and mesh vertices) lying within
                               ``near`` of the other part
    points_other : (Q, 3)      the closest points on the other part's triangles
    point_part : (Q,) int64    which part of the pair each point belongs to
    point_distance : (Q,)      distance of each point to the other part
    near : float               the largest distance stored, metres
    """

    pairs: np.ndarray
    distance: np.ndarray
    point_offsets: np.ndarray
    points: np.ndarray
    points_other: np.ndarray
    point_part: np.ndarray
    point_distance: np.ndarray
    near: float

    def within(self, threshold: float) -> np.ndarray:
        """(k, 2) pairs in contact at ``threshold`` metres."""
        return self.pairs[self.distance <= threshold]

    def points_of(self, k: int, threshold: float | None = None):
        """Contact points of pair ``k``: (points, closest points on other part, part ids)."""
        sl = slice(self.point_offsets[k], self.point_offsets[k + 1])
        sel = np.ones(sl.stop - sl.start, bool) if threshold is None else self.point_distance[sl] <= threshold
        return self.points[sl][sel], self.points_other[sl][sel], self.point_part[sl][sel]

    def to_arrays(self, prefix: str = "contact_") -> dict[str, np.ndarray]:
        return {prefix + k: getattr(self, k) for k in
                ("pairs", "distance", "point_offsets", "points", "points_other", "point_part", "point_distance")}

    @classmethod
    def from_arrays(cls, arrays, near: float, prefix: str = "contact_") -> "Contacts":
        return cls(*(np.asarray(arrays[prefix + k]) for k in
                     ("pairs", "distance", "point_offsets", "points", "points_other", "point_part",
                      "point_distance")), near=near)

    @classmethod
    def empty(cls, near: float) -> "Contacts":
        z3 = np.zeros((0, 3))
        return cls(np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(1, np.int64), z3, z3,
                   np.zeros(0, np.int64), np.zeros(0), near)


def find_contacts(parts, samples: PartSamples, spacing: float, near: float, workers: int = 1) -> Contacts:
    """Find every pair of parts whose surfaces come within ``near`` metres.

    Parameters
    ----------
    parts : sequence with ``vertices`` (n, 3) and ``faces`` (m, 3) per part
    samples : PartSamples of those parts (spacing ``spacing``)
    spacing : float    the sample spacing used, metres
    near : float       largest distance to keep, metres
    workers : int      processes for the exact distance queries (used for large shapes only)
    """
    n_parts = len(parts)
    if n_parts < 2 or len(samples.points) == 0:
        return Contacts.empty(near)
    # a sample within `near` of the other surface has one of its samples within near + cover
    radius = near + COVERAGE * spacing
    tree = cKDTree(samples.points)
    close = tree.query_pairs(radius, output_type="ndarray").reshape(-1, 2)
    pa, pb = samples.part[close[:, 0]], samples.part[close[:, 1]]
    cross = pa != pb
    close, pa, pb = close[cross], pa[cross], pb[cross]
    # (sample, other part) candidates in both directions, deduplicated
    cand_sample = np.concatenate([close[:, 0], close[:, 1]])
    cand_target = np.concatenate([pb, pa])
    key = np.unique(cand_target * len(samples.points) + cand_sample)
    cand_target, cand_sample = key // len(samples.points), key % len(samples.points)

    # query points: the samples, plus the vertices of each candidate partner that lie near
    # the target: a vertex resting on the other part's face (a thin rod's end, a knob)
    # gives an exact zero even where no sample landed close to the contact
    n_samples = len(samples.points)
    vertex_offsets = np.concatenate([[0], np.cumsum([len(p.vertices) for p in parts])]) + n_samples
    points = np.concatenate([samples.points] + [np.asarray(p.vertices, dtype=np.float64) for p in parts])
    point_part = np.concatenate([samples.part] + [np.full(len(p.vertices), i, np.int64) for i, p in enumerate(parts)])
    # partners whose boxes (grown by `near`) overlap: only their vertices can be near
    box_lo = np.stack([p.vertices.min(0) for p in parts]) - near
    box_hi = np.stack([p.vertices.max(0) for p in parts]) + near
    overlap = np.all((box_lo[:, None] <= box_hi[None]) & (box_hi[:, None] >= box_lo[None]), axis=2)
    np.fill_diagonal(overlap, False)
    bounds = np.searchsorted(cand_target, np.arange(n_parts + 1))
    ctx = _TargetContext(parts, samples, points, cand_sample, bounds, overlap, box_lo, box_hi, vertex_offsets,
                         radius, spacing, near)
    n_faces = sum(len(p.faces) for p in parts)
    records = fork_map(_target_contacts, n_parts, ctx, weights=[len(p.faces) for p in parts],
                       workers=workers if n_faces >= PARALLEL_MIN_FACES else 1)
    found = [(t, r) for t, r in enumerate(records) if r is not None]
    if not found:
        return Contacts.empty(near)
    q_idx = np.concatenate([r[0] for _, r in found])
    tgt = np.concatenate([np.full(len(r[0]), t, np.int64) for t, r in found])
    dist = np.concatenate([r[1] for _, r in found])
    closest = np.concatenate([r[2] for _, r in found])
    src = point_part[q_idx]
    lo, hi = np.minimum(src, tgt), np.maximum(src, tgt)
    pair_key = lo * n_parts + hi
    order = np.lexsort((q_idx, pair_key))
    pair_key, q_idx, src, dist, closest = pair_key[order], q_idx[order], src[order], dist[order], closest[order]
    uniq, start = np.unique(pair_key, return_index=True)
    offsets = np.concatenate([start, [len(pair_key)]]).astype(np.int64)
    min_dist = np.minimum.reduceat(dist, start)
    pairs = np.stack([uniq // n_parts, uniq % n_parts], axis=1).astype(np.int64)
    return Contacts(pairs, min_dist, offsets, points[q_idx], closest, src.astype(np.int64), dist, near)


PARALLEL_MIN_FACES = 400_000  # below this, starting processes costs more than it saves


@dataclass
class _TargetContext:
    parts: list
    samples: PartSamples
    points: np.ndarray          # samples, then every part's vertices
    cand_sample: np.ndarray     # candidate samples, grouped by target (see bounds)
    bounds: np.ndarray
    overlap: np.ndarray         # (P, P) grown boxes overlap
    box_lo: np.ndarray
    box_hi: np.ndarray
    vertex_offsets: np.ndarray  # where each part's vertices start in `points`
    radius: float
    spacing: float
    near: float


def _target_contacts(t: int, ctx: _TargetContext):
    """Points of other parts within ``near`` of part ``t``: (point ids, distances, closest points)."""
    idx = [ctx.cand_sample[ctx.bounds[t]:ctx.bounds[t + 1]]]
    partners = np.flatnonzero(ctx.overlap[t]).tolist()
    own = cKDTree(ctx.samples.of_part(t)) if partners else None
    for src in partners:
        v = ctx.parts[src].vertices
        inside = np.flatnonzero(np.all((v >= ctx.box_lo[t]) & (v <= ctx.box_hi[t]), axis=1))
        if len(inside) == 0:
            continue
        # a vertex within `near` of the target has a target sample within near + cover
        d, _ = own.query(v[inside], k=1, distance_upper_bound=ctx.radius)
        band = np.isfinite(d)
        inside, d = inside[band], d[band]
        if len(inside) > 64:
            # dense meshes: per cell of half a sample spacing keep only the vertex closest
            # to the target's samples (the others add queries, not contacts)
            cells = np.floor(v[inside] / (0.5 * ctx.spacing)).astype(np.int64)
            cells -= cells.min(axis=0)
            span = cells.max(axis=0) + 1
            key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
            order = np.lexsort((d, key))
            first = np.concatenate([[True], key[order][1:] != key[order][:-1]])
            inside = inside[order[first]]
        idx.append(inside + ctx.vertex_offsets[src])
    idx = np.concatenate(idx)
    if len(idx) == 0:
        return None
    part = ctx.parts[t]
    v = np.ascontiguousarray(part.vertices, dtype=np.float64)
    query = np.ascontiguousarray(ctx.points[idx])
    f = faces_near(v, np.asarray(part.faces, dtype=np.int64), query, ctx.near)
    if len(f) == 0:
        return None
    d, closest, _ = closest_points(query, v, f)
    ok = d <= ctx.near
    if not ok.any():
        return None
    closest = closest[ok]
    return idx[ok], d[ok], closest


_DILATE2 = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)


def faces_near(vertices: np.ndarray, faces: np.ndarray, query: np.ndarray, near: float) -> np.ndarray:
    """The faces (rows of ``faces`` (F, 3) into ``vertices`` (V, 3)) that can come within
    ``near`` of any of the ``query`` points (Q, 3): a superset of those that do, never
    missing one, for an exact point-to-mesh query over fewer faces.

    Query points mark grid cells of size ``near``. A face no wider than a cell on any axis
    has all its points within one cell of its centroid, so if it comes within ``near`` of
    a query its centroid's cell is within two cells of the query's: faces whose centroid
    cell is not marked (dilated by two) are dropped; wider faces are always kept. This
    spares pcu from building its AABB tree over the whole part when the contact is a small
    patch of it.
    """
    cell = max(near, 1e-12)
    origin = query.min(0) - 3 * cell
    qc = np.floor((query - origin) / cell).astype(np.int64)
    dims = qc.max(0) + 6
    qkey = np.unique((qc[:, 0] * dims[1] + qc[:, 1]) * dims[2] + qc[:, 2])
    qc = np.stack([qkey // (dims[1] * dims[2]), (qkey // dims[2]) % dims[1], qkey % dims[2]], axis=1)
    marked = (qc[:, None, :] + _DILATE2[None]).reshape(-1, 3)
    occupied = np.unique((marked[:, 0] * dims[1] + marked[:, 1]) * dims[2] + marked[:, 2])
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    lo = np.minimum(np.minimum(v0, v1), v2)
    hi = np.maximum(np.maximum(v0, v1), v2)
    wide = ((hi - lo) > cell).any(axis=1)
    c = np.floor(((v0 + v1 + v2) / 3.0 - origin) / cell).astype(np.int64)
    inside = ((c >= 0) & (c < dims)).all(axis=1)
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    hit = inside & np.isin(key, occupied)
    return np.ascontiguousarray(faces[wide | hit])


def adjacency(n_parts: int, contacts: Contacts, threshold: float, centers: np.ndarray):
    """Part adjacency for the hierarchy: contacts within ``threshold``, plus links that join
    otherwise disconnected groups of parts through their closest pair.

    Real models have floating parts (a lamp shade hovering over its bulb). The hierarchy
    must keep every node connected, so each disconnected group is linked to its nearest
    group (minimum stored distance, else nearest centres) — a minimum spanning forest
    over the groups. Returns (edges (E, 2), is_contact (E,) bool).
    """
    edges = contacts.within(threshold)
    if n_parts <= 1:
        return edges.reshape(-1, 2), np.ones(len(edges), bool)
    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_parts, n_parts))
    n_groups, label = connected_components(g, directed=False)
    if n_groups == 1:
        return edges, np.ones(len(edges), bool)
    # distance between parts: stored pair distance where known, else centre distance
    # (offset so that a stored distance always wins)
    d = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    d += d.max() + 1.0
    if len(contacts.pairs):
        d[contacts.pairs[:, 0], contacts.pairs[:, 1]] = contacts.distance
        d[contacts.pairs[:, 1], contacts.pairs[:, 0]] = contacts.distance
    # the best link between every two groups
    ii, jj = np.triu_indices(n_parts, 1)
    cross = label[ii] != label[jj]
    ii, jj = ii[cross], jj[cross]
    ga, gb = np.minimum(label[ii], label[jj]), np.maximum(label[ii], label[jj])
    dist = d[ii, jj]
    order = np.lexsort((dist, gb, ga))
    ga, gb, ii, jj, dist = ga[order], gb[order], ii[order], jj[order], dist[order]
    first = np.concatenate([[True], (ga[1:] != ga[:-1]) | (gb[1:] != gb[:-1])])
    ga, gb, ii, jj, dist = ga[first], gb[first], ii[first], jj[first], dist[first]
    group_graph = coo_matrix((dist + 1e-12, (ga, gb)), shape=(n_groups, n_groups))
    mst = minimum_spanning_tree(group_graph).tocoo()
    link_of = {(a, b): (i, j) for a, b, i, j in zip(ga.tolist(), gb.tolist(), ii.tolist(), jj.tolist())}
    links = np.array([link_of[(min(a, b), max(a, b))] for a, b in zip(mst.row.tolist(), mst.col.tolist())],
                     dtype=np.int64).reshape(-1, 2)
    all_edges = np.concatenate([edges, links]) if len(edges) else links
    is_contact = np.concatenate([np.ones(len(edges), bool), np.zeros(len(links), bool)])
    return all_edges, is_contact
