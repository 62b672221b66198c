"""Dominant part-level symmetry by RANSAC (thesis section 5.2.1, after Berner et al. 2008).

A candidate transformation is proposed from two parts (reflection: the plane bisecting
their centres; translation: the offset between them) or three (rotation: the circle through
their centres). Its support is the fraction of parts whose centre it maps onto the centre of
a part with similar PCA singular values. Reflection is tried first, then translation, then
rotation; each is accepted at >= 80 % support. The winner is refined by least squares over
its matched parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

KINDS = ("reflection", "translation", "rotation", "none")


@dataclass
class Symmetry:
    """A symmetry transformation of a set of parts.

    ``part_map[i]`` is the index (into the same part list) of the part that part ``i`` maps
    onto, or -1; for translations and rotations ``part_map`` uses the forward transform
    and ``part_map_inverse`` the inverse one (a part at the end of a row only maps one way).
    """

    kind: str = "none"
    support: float = 0.0
    normal: np.ndarray | None = None     # reflection: unit plane normal
    point: np.ndarray | None = None      # reflection: a point on the plane
    offset: np.ndarray | None = None     # translation vector, metres
    axis: np.ndarray | None = None       # rotation axis (unit)
    center: np.ndarray | None = None     # rotation centre
    angle: float = 0.0                   # rotation angle, radians
    part_map: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    part_map_inverse: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def apply(self, points: np.ndarray, inverse: bool = False) -> np.ndarray:
        """Map points (n, 3) through the transform (or its inverse)."""
        p = np.asarray(points, dtype=np.float64)
        if self.kind == "reflection":
            dist = (p - self.point) @ self.normal
            return p - 2.0 * dist[:, None] * self.normal
        if self.kind == "translation":
            return p - self.offset if inverse else p + self.offset
        if self.kind == "rotation":
            R = rotation_matrix(self.axis, -self.angle if inverse else self.angle)
            return (p - self.center) @ R.T + self.center
        return p.copy()

    def split_plane(self, centers: np.ndarray):
        """(normal, point) of the plane that splits parts along this symmetry, or None.

        Reflection: the mirror plane. Translation: the plane normal to the offset through the
        middle of the parts. Rotation: the plane through the axis, half a step from the
        first part's direction, so it separates the arms into two groups.
        """
        if self.kind == "reflection":
            return self.normal, self.point
        if self.kind == "translation":
            n = self.offset / np.linalg.norm(self.offset)
            proj = centers @ n
            mid = 0.5 * (proj.min() + proj.max())
            return n, n * mid
        if self.kind == "rotation":
            radial = centers - self.center
            radial -= np.outer(radial @ self.axis, self.axis)
            k = int(np.argmax(np.linalg.norm(radial, axis=1)))
            u = radial[k] / max(np.linalg.norm(radial[k]), 1e-12)
            d = rotation_matrix(self.axis, 0.5 * self.angle) @ u
            return np.cross(self.axis, d), self.center
        return None

    def to_dict(self) -> dict:
        out = {"kind": self.kind, "support": float(self.support)}
        for k in ("normal", "point", "offset", "axis", "center"):
            v = getattr(self, k)
            if v is not None:
                out[k] = np.asarray(v).tolist()
        if self.kind == "rotation":
            out["angle_deg"] = float(np.degrees(self.angle))
        out["part_map"] = self.part_map.tolist()
        out["part_map_inverse"] = self.part_map_inverse.tolist()
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "Symmetry":
        kw = {k: np.asarray(d[k], float) for k in ("normal", "point", "offset", "axis", "center") if k in d}
        return cls(kind=d["kind"], support=d.get("support", 0.0), angle=np.radians(d.get("angle_deg", 0.0)),
                   part_map=np.asarray(d.get("part_map", []), np.int64),
                   part_map_inverse=np.asarray(d.get("part_map_inverse", []), np.int64), **kw)


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` radians about the unit vector ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / max(np.linalg.norm(a), 1e-300)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@dataclass
class SymmetrySettings:
    support: float = 0.8          # fraction of parts that must map onto a similar part
    position_tol: float = 0.01    # centre match tolerance, fraction of the parts' diagonal
    shape_tol: float = 0.15       # relative tolerance on singular values
    shape_abs_tol: float = 0.001  # plus this fraction of the diagonal (tiny parts)
    trials: int = 400             # RANSAC candidates per kind (all pairs when fewer)
    seed: int = 0


def detect_symmetry(centers: np.ndarray, singular_values: np.ndarray, scale: float | None = None,
                    settings: SymmetrySettings | None = None) -> Symmetry:
    """Dominant symmetry of parts given their centres (n, 3) and singular values (n, 3).

    Parameters
    ----------
    centers : (n, 3) float, metres
    singular_values : (n, 3) float, sorted descending per part, metres
    scale : float, optional
        Size the tolerances are relative to (default: diagonal of the centres' bounds).

    Returns
    -------
    Symmetry of kind ``"reflection"``, ``"translation"``, ``"rotation"`` or ``"none"``.
    """
    s = settings or SymmetrySettings()
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    sv = np.asarray(singular_values, dtype=np.float64).reshape(-1, 3)
    n = len(centers)
    if n < 2:
        return Symmetry(part_map=np.full(n, -1), part_map_inverse=np.full(n, -1))
    if scale is None:
        scale = float(np.linalg.norm(np.ptp(centers, axis=0)))
    scale = max(scale, 1e-9)
    tol = s.position_tol * scale
    rng = np.random.default_rng(s.seed)
    similar = _similar_shape(sv, s.shape_tol, s.shape_abs_tol * scale)
    tree = cKDTree(centers)
    ii, jj = np.nonzero(np.triu(similar, 1))
    far = np.linalg.norm(centers[jj] - centers[ii], axis=1) > tol
    ii, jj = ii[far], jj[far]
    if len(ii) == 0:
        return Symmetry(part_map=np.full(n, -1), part_map_inverse=np.full(n, -1))
    if len(ii) > s.trials:
        pick = rng.choice(len(ii), s.trials, replace=False)
        ii, jj = ii[pick], jj[pick]

    ident = np.arange(n)

    def evaluate(sym: Symmetry) -> Symmetry:
        fwd = _match(sym.apply(centers), tree, similar, tol)
        inv = _match(sym.apply(centers, inverse=True), tree, similar, tol) if sym.kind != "reflection" else fwd
        sym.part_map, sym.part_map_inverse = fwd, inv
        sym.support = float(_support(fwd[None], inv[None], ident)[0])
        return sym

    def best_of(mapped_fwd: np.ndarray, mapped_inv: np.ndarray | None, tiebreak: np.ndarray) -> tuple[int, float]:
        """Index and support of the best of T candidates given mapped centres (T, n, 3)."""
        T = len(mapped_fwd)
        fwd = _match(mapped_fwd.reshape(-1, 3), tree, similar, tol).reshape(T, n)
        inv = fwd if mapped_inv is None else _match(mapped_inv.reshape(-1, 3), tree, similar, tol).reshape(T, n)
        support = _support(fwd, inv, ident)
        order = np.lexsort((tiebreak, -support))
        return int(order[0]), float(support[order[0]])

    d = centers[jj] - centers[ii]
    # reflection: planes bisecting pairs of similar parts
    normals = d / np.linalg.norm(d, axis=1, keepdims=True)
    points = 0.5 * (centers[ii] + centers[jj])
    signed = np.einsum("tnk,tk->tn", centers[None] - points[:, None], normals)
    mirrored = centers[None] - 2.0 * signed[..., None] * normals[:, None]
    k, support = best_of(mirrored, None, np.zeros(len(ii)))
    if support >= s.support:
        return _refine_reflection(evaluate(Symmetry("reflection", normal=normals[k], point=points[k])), centers, evaluate)

    # translation: offsets between similar parts; prefer the shortest (the row's pitch)
    k, support = best_of(centers[None] + d[:, None], centers[None] - d[:, None], np.linalg.norm(d, axis=1))
    if support >= s.support:
        return _refine_translation(evaluate(Symmetry("translation", offset=d[k])), centers, evaluate)

    # rotation: circles through triples of similar parts; prefer the smallest angle
    cands = [c for c in (_rotation_from_triple(centers[a], centers[b], centers[c])
                         for a, b, c in _similar_triples(similar, centers, tol, s.trials, rng)) if c is not None]
    if cands:
        Rf = np.stack([rotation_matrix(c.axis, c.angle) for c in cands])
        ctr = np.stack([c.center for c in cands])
        local = centers[None] - ctr[:, None]
        fwd = np.einsum("tij,tnj->tni", Rf, local) + ctr[:, None]
        inv = np.einsum("tji,tnj->tni", Rf, local) + ctr[:, None]
        k, support = best_of(fwd, inv, np.array([c.angle for c in cands]))
        if support >= s.support:
            return evaluate(cands[k])
    return Symmetry(part_map=np.full(n, -1), part_map_inverse=np.full(n, -1))


def _support(fwd: np.ndarray, inv: np.ndarray, ident: np.ndarray) -> np.ndarray:
    """(T,) fraction of parts matched either way; 0 where no part moves onto another."""
    ok = (fwd >= 0) | (inv >= 0)
    moved = ((fwd >= 0) & (fwd != ident)).any(axis=1)
    return np.where(moved, ok.mean(axis=1), 0.0)


def _similar_shape(sv: np.ndarray, rel: float, absolute: float) -> np.ndarray:
    diff = np.abs(sv[:, None, :] - sv[None, :, :])
    big = np.maximum(sv[:, None, :], sv[None, :, :])
    return np.all(diff <= rel * big + absolute, axis=2)


def _match(mapped: np.ndarray, tree: cKDTree, similar: np.ndarray, tol: float) -> np.ndarray:
    """For each mapped centre, the nearest similar part within ``tol``, else -1."""
    k = min(4, tree.n)
    dist, idx = tree.query(mapped, k=k, distance_upper_bound=tol)
    dist, idx = dist.reshape(len(mapped), k), idx.reshape(len(mapped), k)
    out = np.full(len(mapped), -1, dtype=np.int64)
    source = np.arange(len(mapped)) % len(similar)  # mapped may stack T candidates of n parts
    for col in range(k - 1, -1, -1):  # nearest similar candidate wins
        cand = idx[:, col]
        valid = np.isfinite(dist[:, col]) & (cand < tree.n)
        rows = np.flatnonzero(valid)
        good = similar[source[rows], cand[rows]]
        out[rows[good]] = cand[rows[good]]
    return out


def _refine_reflection(sym: Symmetry, centers, evaluate) -> Symmetry:
    i = np.arange(len(centers))
    m = sym.part_map
    pairs = (m >= 0) & (m != i)
    if not pairs.any():
        return sym
    d = centers[m[pairs]] - centers[pairs]
    d *= np.sign(d @ sym.normal)[:, None]
    normal = d.sum(0)
    normal /= np.linalg.norm(normal)
    on_plane = 0.5 * (centers[pairs] + centers[m[pairs]])
    point = normal * float(np.mean(on_plane @ normal))
    refined = evaluate(Symmetry("reflection", normal=normal, point=point))
    return refined if refined.support >= sym.support else sym


def _refine_translation(sym: Symmetry, centers, evaluate) -> Symmetry:
    m = sym.part_map
    ok = m >= 0
    if not ok.any():
        return sym
    offset = (centers[m[ok]] - centers[ok]).mean(0)
    refined = evaluate(Symmetry("translation", offset=offset))
    return refined if refined.support >= sym.support else sym


def _similar_triples(similar, centers, tol, trials, rng):
    n = len(centers)
    triples = []
    groups = {}
    for i in range(n):
        key = tuple(np.flatnonzero(similar[i]))
        groups.setdefault(key, []).append(i)
    members = [np.asarray(g) for g in groups.values() if len(g) >= 3]
    if not members:
        return triples
    for _ in range(trials):
        g = members[rng.integers(len(members))]
        triples.append(tuple(rng.choice(g, 3, replace=False)))
    return sorted(set(triples))


def _rotation_from_triple(a, b, c) -> Symmetry | None:
    """The rotation about the circle through three centres, by their smallest angular step."""
    ab, ac = b - a, c - a
    normal = np.cross(ab, ac)
    nn = np.linalg.norm(normal)
    if nn < 1e-12 * max(np.linalg.norm(ab), 1e-12) ** 2:
        return None  # collinear
    axis = normal / nn
    # circumcentre of the triangle
    center = a + (np.dot(ac, ac) * np.cross(normal, ab) + np.dot(ab, ab) * np.cross(ac, normal)) / (2 * nn * nn)
    vs = [p - center for p in (a, b, c)]
    angles = []
    for u, v in ((0, 1), (1, 2), (0, 2)):
        cosang = np.dot(vs[u], vs[v]) / max(np.linalg.norm(vs[u]) * np.linalg.norm(vs[v]), 1e-300)
        ang = float(np.arccos(np.clip(cosang, -1, 1)))
        angles.append(min(ang, 2 * np.pi - ang))
    angle = min(x for x in angles if x > 1e-3) if any(x > 1e-3 for x in angles) else None
    if angle is None:
        return None
    # snap to a whole fraction of a turn when close (n-fold symmetry)
    k = round(2 * np.pi / angle)
    if k >= 2 and abs(2 * np.pi / k - angle) < 0.05:
        angle = 2 * np.pi / k
    return Symmetry("rotation", axis=axis, center=center, angle=angle)
