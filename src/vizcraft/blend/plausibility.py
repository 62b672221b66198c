"""Plausibility of a blend: is it a model a user would keep? (issue #27, spec blend.md)

A contact-gap figure only says that parts which touch are close; these checks say whether
the result is whole. Each is a plain function over a :class:`~.synthesis.BlendSession` and
one of its :class:`~.synthesis.BlendResult` s and returns a :class:`Check`: pass/fail, the
measured value and the limit it was held to.

- :func:`check_attached`: the blend's contact graph (parts within 0.5 % of the source's
  bounding-box diagonal, mesh to mesh) has no more connected components than the input
  with the most.
- :func:`check_complete`: every repeated group of either input (a symmetry group, joined
  with the other symmetry groups of congruent parts: a chair's front and back legs) is in
  the blend whole or not at all, so the blend has as many legs as the source or the target.
- :func:`check_interpenetration`: no part passes through another beyond the contact
  tolerance: the share of a part's surface that lies inside another part's mesh (winding
  number > 1/2) deeper than 0.5 % of the diagonal. Pairs that keep their input's own
  relative placement are the input's design and are not judged; two parts of one input
  that moved apart are judged on what goes beyond their overlap in the input, and a part
  inside a part of the other input on what goes beyond how deep the inputs bury it or the
  other input's version of its node (a bulb inside a shade, :meth:`_Reference.allowance`).
- :func:`check_standing`: for inputs that both stand, the blend set on a floor rests on a
  face of its convex hull within 3 degrees of level, the one below its centre of mass.
- :func:`check_ends`: ``w = 0`` is the source and ``w = 1`` the target, area within 1 %;
  target (and source) parts the matching left out are listed under ``unmatched``.

:func:`check_blend` runs all five. Units: lengths in metres of the blend's frame (the
source's), angles in degrees, areas as fractions.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import igl
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..analysis.contacts import faces_near
from ..analysis.pipeline import ShapeAnalysis
from ..geometry.distance import closest_points

# The annotations name synthesis's BlendSession and BlendResult without importing them
# (never evaluated, see the __future__ import): synthesis imports this module to choose its
# switch order, and tests/architecture forbids the cycle.

CONTACT_FRACTION = 0.005      # contact tolerance, fraction of the source's diagonal
PENETRATION_LIMIT = 0.01      # share of a part's surface allowed deeper than the tolerance inside another
LEVEL_DEGREES = 3.0           # a resting face this close to level stands
AREA_TOLERANCE = 0.01         # ends: relative area error
CONGRUENT_TOLERANCE = 0.05    # relative tolerance on singular values and areas of congruent parts
PROBE_VERTEX_LIMIT = 2000     # parts with more vertices probe contacts with their samples only
HULL_POINT_LIMIT = 200_000    # more hull candidates than this are snapped to a grid first
CHECKS = ("attached", "complete", "interpenetration", "standing", "ends")
UP = np.array([0.0, 1.0, 0.0])  # shapes stand on the ground, Y up (as synthesis assumes)


@dataclass
class Check:
    """One plausibility check: ``passed`` is ``value`` held to ``limit`` (see ``unit``).

    ``applicable`` is False where the check does not apply (standing, for inputs that do
    not stand themselves); such a check passes. ``detail`` holds JSON-ready evidence (the
    offending parts, the inputs' own figures).
    """

    name: str
    passed: bool
    value: float
    limit: float
    unit: str
    detail: dict = field(default_factory=dict)
    applicable: bool = True

    def to_dict(self) -> dict:
        return {"passed": bool(self.passed), "value": _round(self.value), "limit": _round(self.limit),
                "unit": self.unit, "applicable": bool(self.applicable), **self.detail}


@dataclass
class Plausibility:
    """The five checks of one blend, and the seconds they took."""

    checks: dict[str, Check]
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks.values())

    @property
    def failed(self) -> list[str]:
        return [name for name, c in self.checks.items() if not c.passed]

    def to_dict(self) -> dict:
        return {"passed": self.passed, "failed": self.failed, "seconds": round(self.seconds, 4),
                **{name: c.to_dict() for name, c in self.checks.items()}}

    def warnings(self) -> list[str]:
        """One line per failed check, naming it and what was measured."""
        return [f"blend fails the {name} check: {_describe(c)}" for name, c in self.checks.items() if not c.passed]


@dataclass
class PlacedPart:
    """One part as placed in a blend (or in an input, in the blend's frame).

    ``vertices`` (V, 3) and ``probes`` (Q, 3) in metres, as placed; ``motion`` (12,) is
    the motion of the part's node away from where its own shape put it: the linear part
    (3x3, row-major: rotation and scales) and the translation (metres). Two parts of one
    input with the same motion keep that input's relative placement.
    """

    origin: int            # 0: the source, 1: the target
    index: int             # part index in its analysis
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    probes: np.ndarray
    samples: np.ndarray
    area: float
    motion: np.ndarray
    node: int = -1         # the matched node it belongs to in the blend (-1: an input's part)


# ------------------------------------------------------------------------- placing parts
def placed_parts(session: BlendSession, result: BlendResult) -> list[PlacedPart]:
    """The parts of ``result`` in the order :meth:`BlendSession._assemble` wrote them."""
    out, k = [], 0
    for j in range(session.n):
        from_t = bool(result.from_target[j])
        analysis = session.target if from_t else session.source
        ids = session.tgt_nodes[j] if from_t else session.src_nodes[j]
        linear, t = result.linear[j], result.translations[j]
        motion = np.concatenate([np.ravel(linear), t]).astype(np.float64)
        stretch = abs(float(np.linalg.det(linear))) ** (2.0 / 3.0)  # a scaled part's area, near enough for the centre of mass
        for i in ids:
            placed = result.shape.parts[k]
            k += 1
            smp = analysis.samples.of_part(i)
            smp = session.to_blend(smp) if from_t else np.asarray(smp, dtype=np.float64)
            smp = session.place(j, from_t, smp, linear, t)
            out.append(_placed(int(from_t), int(i), placed.name, placed.vertices, placed.faces, smp,
                               float(analysis.areas[i]) * (session.scale ** 2 if from_t else 1.0) * stretch, motion,
                               j))
    return out


def input_parts(session: BlendSession, origin: int) -> list[PlacedPart]:
    """The parts of the source (``origin`` 0) or of the target (1, in the blend's frame)."""
    analysis = session.target if origin else session.source
    out = []
    for i, p in enumerate(analysis.parts):
        v = session.to_blend(p.vertices) if origin else np.asarray(p.vertices, dtype=np.float64)
        smp = analysis.samples.of_part(i)
        smp = session.to_blend(smp) if origin else np.asarray(smp, dtype=np.float64)
        area = float(analysis.areas[i]) * (session.scale ** 2 if origin else 1.0)
        out.append(_placed(origin, i, f"{'target' if origin else 'source'}/{p.name}", v, p.faces, smp, area,
                           np.concatenate([np.eye(3).ravel(), np.zeros(3)])))
    return out


def _placed(origin, index, name, vertices, faces, samples, area, motion, node=-1) -> PlacedPart:
    v = np.asarray(vertices, dtype=np.float64)
    probes = np.concatenate([samples, v]) if len(v) <= PROBE_VERTEX_LIMIT else samples
    return PlacedPart(origin, index, name, v, np.asarray(faces, dtype=np.int64), probes, samples, area, motion, node)


# ------------------------------------------------------------------------- geometry helpers
def _boxes(parts: list[PlacedPart]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([p.vertices.min(0) for p in parts])
    hi = np.array([p.vertices.max(0) for p in parts])
    return lo, hi


def _near_pairs(parts: list[PlacedPart], margin: float) -> np.ndarray:
    """(K, 2) index pairs a < b whose bounding boxes come within ``margin`` metres."""
    lo, hi = _boxes(parts)
    overlap = np.all((lo[:, None, :] <= hi[None, :, :] + margin) & (lo[None, :, :] <= hi[:, None, :] + margin), axis=2)
    a, b = np.nonzero(np.triu(overlap, 1))
    return np.stack([a, b], axis=1)


def _one_way_gap(p: PlacedPart, q: PlacedPart, margin: float) -> float:
    """Smallest distance from ``p``'s probes to ``q``'s triangles, if under ``margin``; else inf."""
    lo, hi = q.vertices.min(0) - margin, q.vertices.max(0) + margin
    probes = p.probes[np.all((p.probes >= lo) & (p.probes <= hi), axis=1)]
    if len(probes) == 0:
        return np.inf
    faces = faces_near(q.vertices, q.faces, probes, margin)
    if len(faces) == 0:
        return np.inf
    d, _, _ = closest_points(probes, q.vertices, faces)
    return float(d.min())


def in_contact(p: PlacedPart, q: PlacedPart, tolerance: float) -> bool:
    """Whether the two placed parts come within ``tolerance`` metres, mesh to mesh.

    Two samples that close settle it at once (a surface distance is at most a sample
    distance); otherwise the probes of each are measured against the other's triangles.
    """
    lo = np.maximum(p.vertices.min(0), q.vertices.min(0)) - tolerance
    hi = np.minimum(p.vertices.max(0), q.vertices.max(0)) + tolerance
    sp = p.samples[np.all((p.samples >= lo) & (p.samples <= hi), axis=1)]
    sq = q.samples[np.all((q.samples >= lo) & (q.samples <= hi), axis=1)]
    if len(sp) and len(sq):
        d, _ = cKDTree(sq).query(sp, distance_upper_bound=tolerance)
        if np.isfinite(d).any():
            return True
    return min(_one_way_gap(p, q, tolerance), _one_way_gap(q, p, tolerance)) <= tolerance


def contact_components(parts: list[PlacedPart], tolerance: float, known=None) -> np.ndarray:
    """(P,) connected-component label of each part under contacts within ``tolerance`` metres.

    ``known(a, b)`` may answer a pair from elsewhere (True/False) or return None to have it
    measured; pairs whose boxes are farther apart than the tolerance are never in contact.
    """
    pairs = []
    for a, b in _near_pairs(parts, tolerance).tolist():
        answer = known(a, b) if known is not None else None
        if answer is None:
            answer = in_contact(parts[a], parts[b], tolerance)
        if answer:
            pairs.append((a, b))
    edges = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(parts), len(parts)))
    return connected_components(g, directed=False)[1]


def _same_placement(p: PlacedPart, q: PlacedPart, diagonal: float) -> bool:
    """Both parts from one input, keeping its relative placement (equal node motions)."""
    return (p.origin == q.origin and bool(np.all(np.abs(p.motion[:9] - q.motion[:9]) <= 1e-9))
            and bool(np.all(np.abs(p.motion[9:] - q.motion[9:]) <= 1e-9 * diagonal)))


def resting_tilt(parts: list[PlacedPart]) -> dict:
    """How the parts, set on a floor, rest: the hull face straight below the centre of mass.

    The centre of mass is that of a shell of uniform density: each part's area times the
    mean of its (area-uniform, blue-noise) samples. The vertical line down from it leaves
    the convex hull of all vertices through one face; set on a floor the shape rests on
    that face's plane if it is level, and tips otherwise. Returns ``{"tilt_deg": angle
    between that face and the floor, "centre_of_mass": (3,) metres}``.
    """
    areas = np.array([p.area for p in parts])
    means = np.array([p.samples.mean(0) for p in parts])
    com = (areas @ means) / max(areas.sum(), 1e-300)
    points = np.concatenate([p.vertices for p in parts])
    if len(points) > HULL_POINT_LIMIT:
        # curved detailed parts put nearly every vertex on the hull: snap to a grid of
        # 0.1 % of the extent first (a tilt changes by under 0.1 degree for a footprint of
        # 10 % of the extent)
        cell = 1e-3 * float(np.linalg.norm(np.ptp(points, axis=0)))
        points = np.unique(np.round(points / cell).astype(np.int64), axis=0) * cell
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return {"tilt_deg": 90.0, "centre_of_mass": com.tolist(), "note": "flat shape: no convex hull"}
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    facing = normals @ -UP
    exits = facing > 1e-12
    # the ray com - s * UP leaves the half-space n.x + d <= 0 at s = -(n.com + d) / (n.down)
    s = np.full(len(normals), np.inf)
    s[exits] = -(normals[exits] @ com + offsets[exits]) / facing[exits]
    s[s < -1e-9] = np.inf
    face = int(np.argmin(s))
    tilt = float(np.degrees(np.arccos(np.clip(facing[face], -1.0, 1.0))))
    return {"tilt_deg": tilt, "centre_of_mass": com.tolist()}


# ------------------------------------------------------------------------- the checks
class _Reference:
    """What the checks compare against, computed once per session: the inputs' contact
    components, whether each stands, repeated groups and the ends' areas."""

    def __init__(self, session: BlendSession):
        # the inputs' contacts within the tolerance are in their analyses (measured mesh to
        # mesh up to 0.5 % of each shape's diagonal, the same fraction the blend is held to)
        analyses = (session.source, session.target)
        self.contacts = [{tuple(sorted(map(int, pair))) for pair in a.contact_pairs(CONTACT_FRACTION)}
                         for a in analyses]
        self.components = []
        for a, pairs in zip(analyses, self.contacts):
            edges = np.asarray(sorted(pairs), dtype=np.int64).reshape(-1, 2)
            g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(a.parts),) * 2)
            self.components.append(int(connected_components(g, directed=False)[0]))
        self.tilts = [resting_tilt(input_parts(session, k))["tilt_deg"] for k in (0, 1)]
        self.groups = [repeated_groups(a) for a in analyses]
        self.ends: Check | None = None  # a property of the session: measured once
        self._inputs: dict[int, list[PlacedPart]] = {}
        self._own_share: dict[tuple[int, int, int], float] = {}
        # the (origin, part index) pair that last failed the interpenetration check: a
        # search over candidate blends tests it first
        self.last_offender: set[tuple[int, int]] | None = None

    def _parts(self, session: BlendSession, origin: int) -> list[PlacedPart]:
        if origin not in self._inputs:
            self._inputs[origin] = input_parts(session, origin)
        return self._inputs[origin]

    def own_share(self, session: BlendSession, origin: int, i: int, j: int, tol: float) -> float:
        """Share of part ``i``'s surface inside part ``j`` as its input ``origin`` placed them."""
        key = (origin, i, j)
        if key not in self._own_share:
            parts = self._parts(session, origin)
            self._own_share[key] = _inside_share(parts[i], parts[j], tol)
        return self._own_share[key]

    def buried(self, session: BlendSession, origin: int, i: int, tol: float, besides=()) -> float:
        """The largest share of part ``i``'s surface inside one other part of its input
        ``origin`` (not counting the parts ``besides``), as that input placed them."""
        parts = self._parts(session, origin)
        p = parts[i]
        worst = 0.0
        for k, q in enumerate(parts):
            if k == i or k in besides or np.any(q.vertices.min(0) > p.vertices.max(0)) or np.any(
                    q.vertices.max(0) < p.vertices.min(0)):
                continue
            worst = max(worst, self.own_share(session, origin, i, k, tol))
        return worst

    def allowance(self, session: BlendSession, p: PlacedPart, tol: float) -> float:
        """How deep inside other parts the inputs themselves bury ``p``: the share of ``p``
        inside another part of its own input, or that of the other input's version of
        ``p``'s node inside that input's other parts (a bulb inside a lamp's shade in the
        target may sit inside the shade when it is the source's bulb), whichever is larger."""
        key = ("allowance", p.origin, p.index, p.node)
        if key not in self._own_share:
            share = self.buried(session, p.origin, p.index, tol)
            if p.node >= 0:
                other = 1 - p.origin
                node = session.tgt_nodes[p.node] if other else session.src_nodes[p.node]
                share = max([share] + [self.buried(session, other, int(i), tol, set(map(int, node))) for i in node])
            self._own_share[key] = share
        return self._own_share[key]


_REFERENCES = weakref.WeakKeyDictionary()


def _reference(session: BlendSession) -> _Reference:
    if session not in _REFERENCES:
        _REFERENCES[session] = _Reference(session)
    return _REFERENCES[session]


def repeated_groups(analysis: ShapeAnalysis) -> list[list[int]]:
    """Groups of repeated parts of one shape: lists of part indices, each of two or more.

    A group is a finest-level symmetry group of the hierarchy; groups whose parts are
    congruent (sorted PCA singular values and areas within 5 %) are one group, so that a
    chair whose mirror symmetry pairs its front legs and its back legs separately still
    has one group of four legs.
    """
    h = analysis.hierarchy
    by_group: dict[int, list[int]] = {}
    for node in h.level(h.depth - 1):
        if node.group >= 0:
            by_group.setdefault(node.group, []).extend(int(i) for i in node.parts)
    groups = [sorted(set(g)) for g in by_group.values() if len(set(g)) >= 2]
    if not groups:
        return []
    sv = np.sort(analysis.singular_values, axis=1)
    areas = np.asarray(analysis.areas, dtype=np.float64)

    def signature(g):
        return sv[g].mean(0), areas[g].mean()

    parent = list(range(len(groups)))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    sigs = [signature(g) for g in groups]
    floor = 1e-3 * analysis.diagonal
    for a in range(len(groups)):
        for b in range(a + 1, len(groups)):
            (sa, aa), (sb, ab) = sigs[a], sigs[b]
            if (np.all(np.abs(sa - sb) <= CONGRUENT_TOLERANCE * np.maximum(sa, sb) + floor)
                    and abs(aa - ab) <= CONGRUENT_TOLERANCE * max(aa, ab)):
                parent[find(a)] = find(b)
    merged: dict[int, list[int]] = {}
    for a, g in enumerate(groups):
        merged.setdefault(find(a), []).extend(g)
    return [sorted(g) for g in merged.values()]


def check_attached(session: BlendSession, result: BlendResult, parts: list[PlacedPart] | None = None) -> Check:
    """The blend has no more contact-connected groups of parts than the input with the most."""
    parts = parts if parts is not None else placed_parts(session, result)
    ref = _reference(session)
    diagonal = session.source.diagonal

    def known(a, b):  # an input's own pair, placed as the input placed it: as in the input
        p, q = parts[a], parts[b]
        if _same_placement(p, q, diagonal):
            return tuple(sorted((p.index, q.index))) in ref.contacts[p.origin]
        return None

    labels = contact_components(parts, CONTACT_FRACTION * diagonal, known)
    n = int(labels.max()) + 1
    limit = max(ref.components)
    detail = {"inputs": ref.components}
    if n > limit:
        # name the parts of every component but the largest: what floats
        sizes = np.bincount(labels, weights=[p.area for p in parts])
        main = int(np.argmax(sizes))
        detail["detached"] = [p.name for p, lab in zip(parts, labels) if lab != main]
    return Check("attached", n <= limit, n, limit, "components", detail)


def check_complete(session: BlendSession, result: BlendResult) -> Check:
    """Every repeated group of either input is in the blend whole or not at all.

    Value: the number of repeated groups present only in part; each is listed with its
    count in the blend and in its input.
    """
    ref = _reference(session)
    present = [np.zeros(len(session.source.parts), bool), np.zeros(len(session.target.parts), bool)]
    for j in range(session.n):
        t = bool(result.from_target[j])
        present[int(t)][session.tgt_nodes[j] if t else session.src_nodes[j]] = True
    broken = []
    for origin, (analysis, groups) in enumerate(zip((session.source, session.target), ref.groups)):
        for g in groups:
            k = int(present[origin][g].sum())
            if 0 < k < len(g):
                broken.append({"input": "target" if origin else "source", "in_blend": k, "in_input": len(g),
                               "parts": [analysis.parts[i].name for i in g]})
    return Check("complete", not broken, len(broken), 0, "partial groups", {"partial": broken})


def check_interpenetration(session: BlendSession, result: BlendResult,
                           parts: list[PlacedPart] | None = None, first_offender: bool = False) -> Check:
    """No part's surface lies inside another part deeper than the contact tolerance.

    For each pair of parts whose relative placement is not their input's own (different
    inputs, or nodes moved differently), the samples of one inside the other's bounding
    box shrunk by the tolerance are tested with the fast winding number (inside: > 1/2)
    and, if inside, their distance to the other's surface (deeper than the tolerance).
    Value: the largest share of a part's surface area that passes through another.

    ``first_offender``: stop at the first pair over the limit (the value is then a lower
    bound), testing first the pair that offended last in this session: a search over
    candidate blends that needs only pass or fail.
    """
    parts = parts if parts is not None else placed_parts(session, result)
    tol = CONTACT_FRACTION * session.source.diagonal
    ref = _reference(session)
    worst, where = 0.0, None
    offenders = []
    pairs = _near_pairs(parts, 0.0).tolist()
    if first_offender and ref.last_offender is not None:
        ident = [(p.origin, p.index) for p in parts]
        pairs.sort(key=lambda ab: {ident[ab[0]], ident[ab[1]]} != ref.last_offender)
    for a, b in pairs:
        pa, pb = parts[a], parts[b]
        if _same_placement(pa, pb, session.source.diagonal):
            continue  # the input's own design
        for p, q in ((pa, pb), (pb, pa)):
            share = _inside_share(p, q, tol)
            if share > 0 and p.origin == q.origin:
                # two parts of one input moved apart: only what goes beyond the input's
                # own overlap of the two (a leg its modeller sank into the seat) counts
                share = max(0.0, share - ref.own_share(session, p.origin, p.index, q.index, tol))
            if share > PENETRATION_LIMIT and p.origin != q.origin:
                # parts of the two inputs: only what goes beyond the inputs' own burying of
                # such a part counts
                share = max(0.0, share - ref.allowance(session, p, tol))
            if share > PENETRATION_LIMIT:
                offenders.append({"part": p.name, "inside": q.name, "share": round(share, 4)})
                ref.last_offender = {(p.origin, p.index), (q.origin, q.index)}
            if share > worst:
                worst, where = share, (p.name, q.name)
        if first_offender and offenders:
            break
    detail = {"worst_pair": list(where) if where else None, "offenders": offenders}
    return Check("interpenetration", worst <= PENETRATION_LIMIT, worst, PENETRATION_LIMIT,
                 "share of a part's area inside another", detail)


def _inside_share(p: PlacedPart, q: PlacedPart, tol: float) -> float:
    """Share of ``p``'s samples inside ``q``'s mesh farther than ``tol`` from its surface."""
    lo, hi = q.vertices.min(0) + tol, q.vertices.max(0) - tol
    if np.any(lo >= hi):
        return 0.0  # q is thinner than twice the tolerance: nothing can be deeper inside
    pts = p.samples[np.all((p.samples > lo) & (p.samples < hi), axis=1)]
    if len(pts) == 0:
        return 0.0
    wn = igl.fast_winding_number(np.ascontiguousarray(q.vertices), np.ascontiguousarray(q.faces),
                                 np.ascontiguousarray(pts))
    pts = pts[np.abs(wn) > 0.5]
    if len(pts) == 0:
        return 0.0
    faces = faces_near(q.vertices, q.faces, pts, tol)
    if len(faces):
        d, _, _ = closest_points(pts, q.vertices, faces)
        deep = int((d > tol).sum())
    else:  # no triangle within the tolerance of any of them
        deep = len(pts)
    return deep / len(p.samples)


def check_standing(session: BlendSession, result: BlendResult, parts: list[PlacedPart] | None = None) -> Check:
    """Where both inputs stand, the blend rests on a hull face within 3 degrees of level."""
    parts = parts if parts is not None else placed_parts(session, result)
    ref = _reference(session)
    rest = resting_tilt(parts)
    applicable = all(t <= LEVEL_DEGREES for t in ref.tilts)
    detail = {"inputs_tilt_deg": [round(t, 3) for t in ref.tilts]}
    passed = rest["tilt_deg"] <= LEVEL_DEGREES or not applicable
    return Check("standing", passed, rest["tilt_deg"], LEVEL_DEGREES, "degrees", detail, applicable)


def unmatched_parts(session: BlendSession) -> dict:
    """Names of the source and target parts that no matched node holds."""
    out = {}
    for key, analysis, nodes in (("source", session.source, session.src_nodes), ("target", session.target, session.tgt_nodes)):
        held = {int(i) for n in nodes for i in n}
        out[key] = [p.name for i, p in enumerate(analysis.parts) if i not in held]
    return out


def check_ends(session: BlendSession) -> Check:
    """``w = 0`` reproduces the source's area and ``w = 1`` the target's (scaled), within 1 %.

    Value: the larger relative area error of the two ends, measured on the instantiated
    meshes. ``unmatched`` lists the parts the matching left out.
    """
    ref = _reference(session)
    if ref.ends is None:
        ref.ends = _measure_ends(session)
    return ref.ends


def _measure_ends(session: BlendSession) -> Check:
    errors = []
    for sel, analysis, scale in ((np.zeros(session.n, bool), session.source, 1.0),
                                 (np.ones(session.n, bool), session.target, session.scale ** 2)):
        shape = session.instantiate(sel).shape
        got = float(sum(p.area for p in shape.parts))
        want = float(sum(p.area for p in analysis.parts)) * scale
        errors.append(abs(got - want) / max(want, 1e-300))
    unmatched = unmatched_parts(session)
    err = max(errors)
    detail = {"source_area_error": _round(errors[0]), "target_area_error": _round(errors[1]), "unmatched": unmatched}
    return Check("ends", err <= AREA_TOLERANCE and not unmatched["target"], err, AREA_TOLERANCE,
                 "relative area error", detail)


def check_blend(session: BlendSession, result: BlendResult, checks=CHECKS,
                first_failure: bool = False) -> Plausibility:
    """Run the named checks (default all five) on one blend result.

    ``first_failure``: run them in the order given and stop at the first that fails (and
    the interpenetration check at its first offending pair): the verdict then holds only
    the checks run, for a search that needs only pass or fail.

    >>> verdict = check_blend(session, session.blend(0.5))      # doctest: +SKIP
    >>> verdict.passed, verdict.failed                          # doctest: +SKIP
    (True, [])
    """
    unknown = [c for c in checks if c not in CHECKS]
    if unknown:
        raise ValueError(f"unknown plausibility checks {unknown}: use some of {', '.join(CHECKS)}")
    t0 = time.perf_counter()
    parts = placed_parts(session, result)
    runners = {
        "attached": lambda: check_attached(session, result, parts),
        "complete": lambda: check_complete(session, result),
        "interpenetration": lambda: check_interpenetration(session, result, parts, first_offender=first_failure),
        "standing": lambda: check_standing(session, result, parts),
        "ends": lambda: check_ends(session),
    }
    out = {}
    for name in checks:
        out[name] = runners[name]()
        if first_failure and not out[name].passed:
            break
    return Plausibility(out, time.perf_counter() - t0)


def _describe(c: Check) -> str:
    if c.name == "attached":
        return f"{int(c.value)} groups of touching parts, the inputs have at most {int(c.limit)}" + (
            f" (detached: {', '.join(c.detail.get('detached', [])[:4])})" if c.detail.get("detached") else "")
    if c.name == "complete":
        g = c.detail["partial"][0]
        return f"{g['in_blend']} of the {g['in_input']} {g['input']} parts {', '.join(g['parts'][:4])}" + (
            f" and {len(c.detail['partial']) - 1} more partial groups" if len(c.detail["partial"]) > 1 else "")
    if c.name == "interpenetration":
        a, b = c.detail["worst_pair"]
        return f"{100 * c.value:.1f} % of {a} lies inside {b} (limit {100 * c.limit:.0f} %)"
    if c.name == "standing":
        return f"set on a floor it tips by {c.value:.1f} degrees (limit {c.limit:.0f})"
    missing = c.detail["unmatched"]["target"]
    return f"area off by {100 * c.value:.1f} % at an end" + (f"; unmatched target parts: {', '.join(missing[:6])}" if missing else "")


def _round(x):
    return round(float(x), 6) if np.isfinite(x) else None
