"""Blending two analysed shapes: interpolation on matched nodes and contact enforcement.

:class:`BlendSession` matches a target onto a source once (thesis Algorithm 1), then
answers every new weight ``w`` or brush selection quickly enough for a slider:

1. **Interpolation** (thesis 5.2.2): the matched finest-level nodes are ordered; the first
   ``w * n`` come from the target. Symmetric nodes form one *switch unit* and switch
   together; a node never switches back as ``w`` grows. The default order puts the unit
   with the largest conjoined (source + target) area at ``w = 0.5``, decreasing towards
   both ends.
2. **Contact enforcement**: a mass-spring system. Nodes that their own shape's contacts
   hold together form one rigid assembly, so those contacts keep holding. Zero-length
   springs join the contact points that must meet between assemblies: mutual wishes
   always, one-sided wishes only between nodes that mutual contacts do not already hold
   together. It is relaxed Jacobi-style with over-relaxation. Where the thesis ties each
   contact mass to its node centre with a length-keeping spring and then fits a rigid
   motion to the masses, our assemblies translate (the limit of infinitely stiff centre
   springs): a rotation fitted to a handful of contact masses tilts legs and backs for the
   sake of millimetres. Parts are never distorted. A last pass checks every mutual contact
   between the shapes mesh to mesh and moves the lighter assembly to close what the
   springs (which join *mean* contact points) left open.

With ``plausible=True`` (the default) the session also keeps the results a user would
keep (issue #27, :mod:`.plausibility`): a switch unit holds every node of a repeated group
of either shape (a chair's four legs, even where its symmetry pairs front and back legs
separately), and the switch order is chosen unit by unit: the next unit in the requested
order whose switch gives a blend that passes the attached, complete, interpenetration and
standing checks and closes its mutual contacts, looking ahead up to ``candidates`` units, else the requested one. A
weight whose prefix of the order fails still shows the last prefix before it that passed
(so switching stays monotone in ``w``). ``plausible=False`` is the synthesis before that.

The target is first brought to the source's scale: uniform scaling by the ratio of
bounding-box diagonals, with the bounding boxes' bottom centres made to coincide (shapes
stand on the ground, Y up). ``w = 0`` reproduces the source exactly and ``w = 1`` the
target under that one similarity transform.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..analysis.contacts import faces_near
from ..analysis.pipeline import ShapeAnalysis
from ..geometry.distance import closest_points
from ..geometry.shape import Part, Shape
from .matching import Matching, PartMoments, match_shapes
from .plausibility import check_blend, repeated_groups

PROBE_VERTEX_LIMIT = 2000  # nodes with more vertices probe contacts with their samples only
ORDERS = ("middle", "ascending", "descending", "bottom-up", "top-down", "random")
# what the candidate search holds each prefix to ("ends" is a property of the session)
PLAN_CHECKS = ("attached", "complete", "interpenetration", "standing")


class UnknownNodeError(ValueError):
    """A node id that is not one of the session's matched nodes."""


@dataclass
class NodeContacts:
    """Contacts between finest-level nodes of one shape.

    ``pairs[k] = (a, b)`` with ``a != b``; ``point_a[k]`` is the mean contact point on
    node ``a``'s side and ``point_b[k]`` on ``b``'s (metres, the blend's frame).
    """

    pairs: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray


def node_contacts(analysis: ShapeAnalysis, nodes: list[list[int]], threshold: float,
                  transform=None) -> NodeContacts:
    """Node-level contacts from the part contacts within ``threshold`` metres.

    The contact points of all part pairs between two nodes are averaged per side (thesis),
    each part pair's mean counting once.
    """
    node_of = np.full(len(analysis.parts), -1, dtype=np.int64)
    for j, parts in enumerate(nodes):
        node_of[parts] = j
    c = analysis.contacts
    sums: dict[tuple[int, int], list] = {}
    for k, (i, j) in enumerate(c.pairs.tolist()):
        if c.distance[k] > threshold:
            continue
        a, b = int(node_of[i]), int(node_of[j])
        if a == b or a < 0 or b < 0:
            continue
        pts, other, owner = c.points_of(k, threshold)
        if len(pts) == 0:
            continue
        on_i = owner == i  # points on part i, with their closest points on part j
        side_i = np.concatenate([pts[on_i], other[~on_i]])
        side_j = np.concatenate([other[on_i], pts[~on_i]])
        key, (si, sj) = ((a, b), (side_i, side_j)) if a < b else ((b, a), (side_j, side_i))
        acc = sums.setdefault(key, [[], []])
        # one mean per part pair, so a part pair's sample count does not weigh in
        acc[0].append(si.mean(0))
        acc[1].append(sj.mean(0))
    if not sums:
        z = np.zeros((0, 3))
        return NodeContacts(np.zeros((0, 2), np.int64), z, z)
    keys = sorted(sums)
    pa = np.array([np.mean(sums[k][0], axis=0) for k in keys])
    pb = np.array([np.mean(sums[k][1], axis=0) for k in keys])
    if transform is not None:
        pa, pb = transform(pa), transform(pb)
    return NodeContacts(np.array(keys, dtype=np.int64), pa, pb)


@dataclass
class BlendResult:
    """One blended shape and how it was made."""

    shape: Shape
    from_target: np.ndarray          # (n,) bool per matched node
    rotations: np.ndarray            # (n, 3, 3) rigid motion of each node ...
    translations: np.ndarray         # (n, 3)   ... x -> R (x - c) + c + t, c = node centre
    springs: dict = field(default_factory=dict)
    seconds: float = 0.0


class BlendSession:
    """Blend ``target`` into ``source`` at any weight, or brush chosen nodes.

    Examples
    --------
    >>> session = BlendSession(corpus.load("chair_00"), corpus.load("table_00"))  # doctest: +SKIP
    >>> half = session.blend(0.5).shape                                            # doctest: +SKIP
    >>> session.brush([0, 3]).shape                                                # doctest: +SKIP
    """

    def __init__(self, source: ShapeAnalysis, target: ShapeAnalysis, order: str = "middle",
                 contact_fraction: float = 0.001, seed: int = 0, matching: Matching | None = None,
                 iterations: int = 2000, omega: float = 1.3, close_gaps: bool = True,
                 plausible: bool = True, candidates: int = 4):
        if order not in ORDERS:
            raise ValueError(f"unknown order {order!r}: use one of {', '.join(ORDERS)}")
        if candidates < 1:
            raise ValueError(f"candidates must be at least 1, got {candidates}")
        self.source, self.target = source, target
        self.order, self.seed = order, seed
        self.plausible, self.candidates = bool(plausible), int(candidates)
        self._threshold: np.ndarray | None = None
        self.plan: dict = {}
        self.iterations, self.omega, self.close_gaps = iterations, omega, close_gaps
        self._geometry: dict = {}
        # bring the target to the source's scale: uniform scale, bottom centres together
        s = source.diagonal / max(target.diagonal, 1e-12)
        lo_s, hi_s = source.bounds
        lo_t, hi_t = target.bounds
        anchor_s = np.array([(lo_s[0] + hi_s[0]) / 2, lo_s[1], (lo_s[2] + hi_s[2]) / 2])
        anchor_t = np.array([(lo_t[0] + hi_t[0]) / 2, lo_t[1], (lo_t[2] + hi_t[2]) / 2])
        self.scale = float(s)
        self.offset = anchor_s - s * anchor_t
        self.matching = matching or match_shapes(source, target)
        src_nodes, tgt_nodes = self.matching.finest
        self.n = len(src_nodes)
        self.src_nodes, self.tgt_nodes = src_nodes, tgt_nodes

        sm, tm = PartMoments.of(source), PartMoments.of(target)
        self.src_center = np.stack([sm.frame(p)[0] for p in src_nodes])
        self.tgt_center = np.stack([self.to_blend(tm.frame(p)[0]) for p in tgt_nodes])
        self.src_area = np.array([source.areas[p].sum() for p in src_nodes])
        self.tgt_area = np.array([target.areas[p].sum() for p in tgt_nodes]) * s * s
        thr_s = contact_fraction * source.diagonal
        thr_t = contact_fraction * target.diagonal
        self.contacts = (node_contacts(source, src_nodes, thr_s),
                         node_contacts(target, tgt_nodes, thr_t, transform=self.to_blend))
        self._directed_contacts = [self._directed(c) for c in self.contacts]
        self.units = self._switch_units()
        self.contact_gap_limit = 0.005 * source.diagonal

    # ---------------------------------------------------------------- frames
    def to_blend(self, target_points: np.ndarray) -> np.ndarray:
        """Target coordinates -> the blend's (source) frame."""
        return self.scale * np.asarray(target_points, dtype=np.float64) + self.offset

    # ---------------------------------------------------------------- interpolation
    def _switch_units(self) -> np.ndarray:
        """(n,) unit id per matched node: nodes that any symmetry maps onto each other."""
        parent = list(range(self.n))

        def find(x):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for analysis, nodes in ((self.source, self.src_nodes), (self.target, self.tgt_nodes)):
            h = analysis.hierarchy
            group_of_part = np.full(len(analysis.parts), -1, dtype=np.int64)
            for node in h.level(h.depth - 1):
                group_of_part[node.parts] = node.group
            if self.plausible:  # congruent symmetry groups switch as one (all four legs)
                base = max((node.group for node in h.nodes), default=-1) + 1
                for g, parts in enumerate(repeated_groups(analysis)):
                    group_of_part[parts] = base + g
            first_node_of_group: dict[int, int] = {}
            for j, parts in enumerate(nodes):
                for g in set(group_of_part[parts].tolist()):
                    if g < 0:
                        continue
                    if g in first_node_of_group:
                        a, b = find(j), find(first_node_of_group[g])
                        if a != b:
                            parent[a] = b
                    else:
                        first_node_of_group[g] = j
        roots = [find(j) for j in range(self.n)]
        _, unit = np.unique(roots, return_inverse=True)
        return unit

    @property
    def threshold(self) -> np.ndarray:
        """(n,) the weight at which each node switches to the target (monotone in w).

        Planned on first use: with ``plausible`` the plan instantiates and checks up to
        ``candidates`` blends per switch unit (``self.plan`` says how many and which
        prefixes failed).
        """
        if self._threshold is None:
            sequence = self._sequence(self.order, self.seed)
            if self.plausible:
                sequence, passing = self._plan(sequence)
            else:
                passing = [True] * (len(sequence) + 1)
            self._threshold = self._thresholds(sequence, passing)
        return self._threshold

    def _plan(self, sequence: list[int]) -> tuple[list[int], list[bool]]:
        """Choose the switch order unit by unit: the first of the next ``candidates`` units
        (in the requested order) whose switch passes :data:`PLAN_CHECKS` and closes every
        mutual contact within 0.5 % of the diagonal (the spec's contact guarantee), else the
        next one, its prefix marked failing.

        Returns the order and, per prefix length 0..U, whether that prefix passed (the
        empty and the full prefix are the inputs themselves).
        """
        t0 = time.perf_counter()
        remaining, chosen, passing = list(sequence), [], [True]
        sel = np.zeros(self.n, bool)
        tried, rejected = 0, {}
        while remaining:
            pick, ok = remaining[0], True
            if len(remaining) > 1:
                ok = False
                for u in remaining[: self.candidates]:
                    trial = self.instantiate(sel | (self.units == u))
                    verdict = check_blend(self, trial, PLAN_CHECKS)
                    gaps = contact_gaps(self, trial)
                    open_contact = bool(len(gaps) and gaps.max() > self.contact_gap_limit)
                    tried += 1
                    if verdict.passed and not open_contact:
                        pick, ok = u, True
                        break
                    for name in verdict.failed + (["contact_gap"] if open_contact else []):
                        rejected[name] = rejected.get(name, 0) + 1

            remaining.remove(pick)
            chosen.append(pick)
            sel |= self.units == pick
            passing.append(ok)
        self.plan = {"candidates_checked": tried, "rejected_by": rejected,
                     "failing_prefixes": [k for k, ok in enumerate(passing) if not ok],
                     "seconds": round(time.perf_counter() - t0, 4)}
        return chosen, passing

    def _thresholds(self, sequence: list[int], passing: list[bool]) -> np.ndarray:
        """(n,) switch weights from a unit order; a unit whose prefix failed switches with
        the next prefix that passed."""
        n_units = int(self.units.max()) + 1
        counts = np.bincount(self.units, minlength=n_units)
        cumulative = np.concatenate([[0.0], np.cumsum(counts[sequence]) / self.n])
        unit_threshold = np.empty(n_units)
        for i, u in enumerate(sequence):
            k = i + 1
            while not passing[k]:  # the full prefix always passes
                k += 1
            unit_threshold[u] = cumulative[k]
        return unit_threshold[self.units]

    def _sequence(self, order: str, seed: int) -> list[int]:
        """Switch units in the requested ``order``."""
        n_units = int(self.units.max()) + 1
        size = np.bincount(self.units, weights=self.src_area + self.tgt_area, minlength=n_units)
        height = np.bincount(self.units, weights=self.src_center[:, 1], minlength=n_units) / np.bincount(
            self.units, minlength=n_units)
        ids = np.arange(n_units)
        if order == "middle":
            ranked = sorted(ids, key=lambda u: (-size[u], u))
            left, right = [], []
            for i, u in enumerate(ranked[1:]):
                (left if i % 2 == 0 else right).append(u)
            sequence = left[::-1] + ranked[:1] + right
        elif order == "ascending":
            sequence = sorted(ids, key=lambda u: (size[u], u))
        elif order == "descending":
            sequence = sorted(ids, key=lambda u: (-size[u], u))
        elif order == "bottom-up":
            sequence = sorted(ids, key=lambda u: (height[u], u))
        elif order == "top-down":
            sequence = sorted(ids, key=lambda u: (-height[u], u))
        else:  # random
            sequence = list(np.random.default_rng(seed).permutation(n_units))
        return [int(u) for u in sequence]

    def selection(self, w: float) -> np.ndarray:
        """(n,) True where node ``j`` comes from the target at weight ``w``."""
        w = float(np.clip(w, 0.0, 1.0))
        return self.threshold <= w + 1e-12

    def brush_selection(self, nodes, base: np.ndarray | None = None) -> np.ndarray:
        """Selection with the chosen matched nodes (and only those) switched to the target;
        :class:`UnknownNodeError` for an id that is not a matched node."""
        sel = np.zeros(self.n, bool) if base is None else np.array(base, dtype=bool)
        for j in nodes:
            if not 0 <= int(j) < self.n:
                raise UnknownNodeError(f"node {j} does not exist: matched nodes are 0..{self.n - 1}")
            sel[int(j)] = True
        return sel

    # ---------------------------------------------------------------- contacts
    def _directed(self, c: NodeContacts):
        """Each contact both ways: (node j, node k, point on j)."""
        p = c.pairs
        return (np.concatenate([p[:, 0], p[:, 1]]), np.concatenate([p[:, 1], p[:, 0]]),
                np.concatenate([c.point_a, c.point_b]).reshape(-1, 3))

    def _springs(self, sel: np.ndarray) -> "Springs":
        """The contact springs of selection ``sel``.

        Node ``j`` (instantiated from shape A) wishes to touch each node ``k`` it touched
        in A, wherever ``k`` now comes from, at the point A knew on ``j``. A pair whose
        wishes go both ways is mutual: the spring joins the two known points. A one-sided
        wish aims at the point of ``k`` nearest to its own (``pb`` is NaN here).
        """
        js, ks, ps = [], [], []
        for shape, (dj, dk, dp) in enumerate(self._directed_contacts):
            mask = sel[dj] == bool(shape)
            js.append(dj[mask]), ks.append(dk[mask]), ps.append(dp[mask])
        j, k, pj = np.concatenate(js), np.concatenate(ks), np.concatenate(ps)
        if len(j) == 0:
            return Springs.empty()
        key, rev = j * self.n + k, k * self.n + j
        order = np.argsort(key)
        pos = np.searchsorted(key[order], rev)
        pos = np.minimum(pos, len(key) - 1)
        mutual = key[order][pos] == rev
        partner = order[pos]
        keep = ~mutual | (j < k)  # a mutual pair once
        pb = np.where(mutual[:, None], pj[partner], np.nan)
        return Springs(j[keep], pj[keep], k[keep], pb[keep], mutual[keep])

    def solve(self, sel: np.ndarray):
        """Rigid motions (R (n,3,3), t (n,3)) that enforce the contacts of selection ``sel``.

        Nodes held together by their own shape's contacts form one rigid *assembly* (their
        contacts already hold and must keep holding). Every contact wish between two
        assemblies is a zero-length spring; assemblies are masses weighted by area (big
        ones move less). Jacobi relaxation with over-relaxation moves each assembly by the
        weighted mean pull of its springs until they are shorter than 1e-5 of the diagonal,
        or stop shortening (conflicting wishes settle at a compromise).
        """
        centers = np.where(sel[:, None], self.tgt_center, self.src_center)
        # layout: nodes start where their own shape put them, shifted towards the matched
        # node of the other shape in proportion to how much of the blend is the other shape
        frac_t = float(sel.mean())
        start = np.where(sel[:, None], self.tgt_center + (1 - frac_t) * (self.src_center - self.tgt_center),
                         self.src_center + frac_t * (self.tgt_center - self.src_center))
        shift = start - centers
        R = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy()
        springs = self._springs(sel)
        area = np.maximum(np.where(sel, self.tgt_area, self.src_area), 1e-12)
        same = springs.mutual & (sel[springs.a] == sel[springs.b])
        body = _components(self.n, np.stack([springs.a[same], springs.b[same]], axis=1))
        n_body = int(body.max()) + 1
        body_area = np.bincount(body, weights=area, minlength=n_body)
        # an assembly starts at the area-weighted mean of its nodes' shifts (kept rigid)
        Tb = np.stack([np.bincount(body, weights=area * shift[:, k], minlength=n_body) for k in range(3)], 1)
        Tb /= body_area[:, None]
        between = body[springs.a] != body[springs.b]
        mutual_all = _components(self.n, np.stack([springs.a[springs.mutual], springs.b[springs.mutual]], axis=1))
        # one-sided wishes only where mutual contacts do not already hold the two together
        kept = between & (springs.mutual | (mutual_all[springs.a] != mutual_all[springs.b]))
        info = {"assemblies": n_body, "springs": int(kept.sum()), "mutual": int((kept & springs.mutual).sum()),
                "one_sided": int((kept & ~springs.mutual).sum()), "iterations": 0, "residual": 0.0}
        if not kept.any():
            return R, Tb[body], info
        a, b, pa, pb = springs.a[kept], springs.b[kept], springs.pa[kept], springs.pb[kept].copy()
        for i in np.flatnonzero(np.isnan(pb[:, 0])):
            pb[i] = self._nearest_point(int(b[i]), bool(sel[b[i]]), pa[i] + Tb[body[a[i]]] - Tb[body[b[i]]])
        ba, bb = body[a], body[b]
        wa, wb = 1.0 / body_area[ba], 1.0 / body_area[bb]
        share_a, share_b = wa / (wa + wb), wb / (wa + wb)
        degree = np.maximum(np.bincount(np.concatenate([ba, bb]), minlength=n_body), 1).astype(np.float64)
        m = len(a)
        # assembly update = sum over its springs of its share of the residual, one sparse product
        pull = coo_matrix((np.concatenate([share_a, -share_b]), (np.concatenate([ba, bb]), np.concatenate([np.arange(m)] * 2))),
                          shape=(n_body, m)).tocsr().multiply(1.0 / degree[:, None]).tocsr()
        gap = pb - pa
        tol = 1e-5 * self.source.diagonal
        T0, omega, it = Tb.copy(), self.omega, 0
        r0 = float(np.abs(gap + T0[bb] - T0[ba]).max())
        while True:
            Tb = T0.copy()
            diverged = False
            checkpoint = np.inf
            for it in range(1, self.iterations + 1):
                r = gap + Tb[bb] - Tb[ba]  # how far each spring is from closed
                worst = float(np.abs(r).max())
                if worst < tol:
                    break
                if it % 25 == 0:
                    if worst > 0.999 * checkpoint - tol:  # settled at a compromise
                        break
                    checkpoint = worst
                if not np.isfinite(worst) or worst > 10.0 * r0 + 10.0 * tol:
                    diverged = True
                    break
                Tb += omega * (pull @ r)
            if not diverged or omega <= 0.26:
                break
            omega *= 0.5  # over-relaxation too strong for this spring graph: relax gently
        if not np.isfinite(Tb).all():
            Tb = T0
        info.update(iterations=it, residual=float(np.abs(gap + Tb[bb] - Tb[ba]).max()), omega=omega)
        return R, Tb[body], info

    def _nearest_point(self, node: int, from_target: bool, p: np.ndarray) -> np.ndarray:
        analysis = self.target if from_target else self.source
        parts = self.tgt_nodes[node] if from_target else self.src_nodes[node]
        pts = np.concatenate([analysis.samples.of_part(i) for i in parts])
        if from_target:
            pts = self.to_blend(pts)
        return pts[np.argmin(np.linalg.norm(pts - p, axis=1))]

    # ---------------------------------------------------------------- results
    def blend(self, w: float) -> BlendResult:
        return self.instantiate(self.selection(w))

    def brush(self, nodes, base: np.ndarray | None = None) -> BlendResult:
        return self.instantiate(self.brush_selection(nodes, base))

    def instantiate(self, sel: np.ndarray) -> BlendResult:
        t0 = time.perf_counter()
        sel = np.asarray(sel, dtype=bool)
        if sel.all():  # the target itself, in the blend frame
            R, t, info = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy(), np.zeros((self.n, 3)), {}
        elif not sel.any():  # the source itself
            R, t, info = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy(), np.zeros((self.n, 3)), {}
        else:
            R, t, info = self.solve(sel)
            if self.close_gaps:
                t1 = time.perf_counter()
                t, moves = self._close_gaps(sel, t)
                info = {**info, "gap_closing_moves": moves, "gap_closing_s": round(time.perf_counter() - t1, 4)}
        seconds = time.perf_counter() - t0
        return BlendResult(self._assemble(sel, R, t), sel, R, t, info, seconds)

    # ---------------------------------------------------------------- mesh-level contacts
    def node_geometry(self, j: int, from_target: bool):
        """(vertices, faces, probe points) of node ``j`` as instantiated, before its motion.

        Probe points are the node's samples (and, for low-poly nodes, its vertices), in the
        blend frame.
        """
        key = (j, bool(from_target))
        if key not in self._geometry:
            analysis = self.target if from_target else self.source
            ids = self.tgt_nodes[j] if from_target else self.src_nodes[j]
            vs, fs, pts, base = [], [], [], 0
            for i in ids:
                p = analysis.parts[i]
                v = self.to_blend(p.vertices) if from_target else np.asarray(p.vertices, dtype=np.float64)
                smp = analysis.samples.of_part(i)
                vs.append(v)
                pts.append(self.to_blend(smp) if from_target else smp)
                fs.append(np.asarray(p.faces, dtype=np.int64) + base)
                base += len(v)
            V = np.concatenate(vs)
            # probes: the samples, plus the vertices of low-poly nodes (their corners are
            # where contacts are exact); detailed nodes are covered densely by samples
            probes = np.concatenate(pts + [V]) if len(V) <= PROBE_VERTEX_LIMIT else np.concatenate(pts)
            self._geometry[key] = (V, np.concatenate(fs), probes)
        return self._geometry[key]

    def mesh_gap(self, sel: np.ndarray, T: np.ndarray, a: int, b: int):
        """Mesh-to-mesh gap between placed nodes ``a`` and ``b``: (distance, point on a, point on b).

        Only the probes of one node inside the other's box (grown by the 0.5 % contact
        tolerance) and the triangles near them are compared, so a contact between two
        detailed nodes costs its contact region, not their whole meshes. Nodes farther apart
        than the tolerance report the gap between their closest probes.
        """
        margin = 0.005 * self.source.diagonal
        geo = {j: self.node_geometry(j, sel[j]) for j in (a, b)}
        best = (np.inf, None, None)
        for p, q in ((a, b), (b, a)):
            _, _, Qp = geo[p]
            Vq, Fq, _ = geo[q]
            probes = Qp + T[p]
            verts = Vq + T[q]
            lo, hi = verts.min(0) - margin, verts.max(0) + margin
            probes = probes[np.all((probes >= lo) & (probes <= hi), axis=1)]
            if len(probes) == 0:
                continue
            faces = faces_near(verts, Fq, probes, margin)
            d, c, _ = closest_points(probes, verts, faces)
            i = int(np.argmin(d))
            if d[i] < best[0]:
                best = (float(d[i]), probes[i], c[i]) if p == a else (float(d[i]), c[i], probes[i])
        if best[1] is None:  # farther apart than the tolerance: closest probes of the two
            Qa, Qb = geo[a][2] + T[a], geo[b][2] + T[b]
            d, j = cKDTree(Qb).query(Qa)
            i = int(np.argmin(d))
            best = (float(d[i]), Qa[i], Qb[j[i]])
        return best

    def _close_gaps(self, sel: np.ndarray, T: np.ndarray, rounds: int = 4):
        """Close, on the meshes, the mutual contacts the springs left open.

        Springs join mean contact points, which can lie off a surface (a split or bent
        patch), so a closed spring is not always a closed contact. Each open mutual contact
        between the two shapes moves the lighter side's same-shape assembly (the nodes its
        own shape's contacts hold to it) by the mesh-to-mesh gap vector.
        """
        T = T.copy()
        springs = self._springs(sel)
        m = springs.mutual
        cross = m & (sel[springs.a] != sel[springs.b])
        same = m & ~cross
        assembly = _components(self.n, np.stack([springs.a[same], springs.b[same]], axis=1))
        area = np.where(sel, self.tgt_area, self.src_area)
        assembly_area = np.bincount(assembly, weights=area)
        limit = 0.001 * self.source.diagonal
        moves = 0
        pairs = list(zip(springs.a[cross].tolist(), springs.b[cross].tolist()))
        for _ in range(rounds):
            changed = False
            for a, b in pairs:
                gap, qa, qb = self.mesh_gap(sel, T, a, b)
                if gap <= limit or assembly[a] == assembly[b]:
                    continue
                # move the lighter assembly so the closest points meet
                if assembly_area[assembly[a]] <= assembly_area[assembly[b]]:
                    T[assembly == assembly[a]] += qb - qa
                else:
                    T[assembly == assembly[b]] += qa - qb
                moves += 1
                changed = True
            if not changed:
                break
        return T, moves

    def _assemble(self, sel: np.ndarray, R: np.ndarray, t: np.ndarray) -> Shape:
        materials = list(self.source.materials) + list(self.target.materials)
        offset = len(self.source.materials)
        parts = []
        for j in range(self.n):
            from_t = bool(sel[j])
            analysis = self.target if from_t else self.source
            c = self.tgt_center[j] if from_t else self.src_center[j]
            for i in (self.tgt_nodes[j] if from_t else self.src_nodes[j]):
                p = analysis.parts[i]
                v = self.to_blend(p.vertices) if from_t else p.vertices
                if not (np.array_equal(R[j], np.eye(3)) and not t[j].any()):  # exact when unmoved
                    v = (v - c) @ R[j].T + c + t[j]
                parts.append(Part(f"{'target' if from_t else 'source'}/{p.name}", v, p.faces,
                                  p.material + (offset if from_t else 0), p.node))
        name = f"{self.source.name}+{self.target.name}"
        return Shape(name, parts, materials, None, [])


def contact_gaps(session: "BlendSession", result: BlendResult) -> np.ndarray:
    """(K,) mesh-to-mesh gap of every mutual contact of ``result`` (metres).

    Measured on the placed meshes, not on the springs: from each node's samples and
    vertices to the other node's triangles, both ways.
    """
    springs = session._springs(result.from_target)
    pairs = zip(springs.a[springs.mutual].tolist(), springs.b[springs.mutual].tolist())
    return np.asarray([session.mesh_gap(result.from_target, result.translations, a, b)[0] for a, b in pairs])


@dataclass
class Springs:
    """Zero-length contact springs: node ``a`` at ``pa`` to node ``b`` at ``pb`` (NaN: one-sided)."""

    a: np.ndarray
    pa: np.ndarray
    b: np.ndarray
    pb: np.ndarray
    mutual: np.ndarray

    @property
    def count(self) -> int:
        return len(self.a)

    @classmethod
    def empty(cls) -> "Springs":
        z = np.zeros((0, 3))
        return cls(np.zeros(0, np.int64), z, np.zeros(0, np.int64), z, np.zeros(0, bool))


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    """(n,) connected-component label of each node under the given pairs."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]
