"""Blending two analysed shapes: interpolation on matched nodes and contact enforcement.

:class:`BlendSession` matches a target onto a source once (thesis Algorithm 1), then
answers every new weight ``w`` or brush selection quickly enough for a slider:

1. **Interpolation** (thesis 5.2.2): the matched finest-level nodes are ordered; the first
   ``w * n`` come from the target. Symmetric nodes form one *switch unit* and switch
   together; a node never switches back as ``w`` grows. The default order puts the unit
   with the largest conjoined (source + target) area at ``w = 0.5``, decreasing towards
   both ends.
2. **Placement** (:meth:`BlendSession.layout`): each node starts *moved* (where its own
   shape had it, shifted towards its match), *snapped* (an incoming node fitted into the box
   of the node it replaces, the majority shape's nodes staying) or *interpolated* (every
   node fitted into the interpolation of the two matched boxes). Fitting turns an elongated
   node's long axis onto the box's and scales it per axis (``BlendResult.rotations`` and
   ``scales``).
3. **Contact enforcement**: a mass-spring system. Nodes that their own shape's contacts
   hold together (and that the placement keeps together) form one rigid assembly, so those
   contacts keep holding. Zero-length springs join the contact points that must meet
   between assemblies: mutual wishes always, one-sided wishes only between nodes that
   mutual contacts do not already hold together. It is relaxed Jacobi-style with
   over-relaxation. Where the thesis ties each contact mass to its node centre with a
   length-keeping spring and then fits a rigid motion to the masses, our assemblies
   translate (the limit of infinitely stiff centre springs): a rotation fitted to a handful
   of contact masses tilts legs and backs for the sake of millimetres, so rotations come
   from the placement's long axes instead. A last pass checks every mutual contact between
   the shapes mesh to mesh and moves the lighter assembly to close what the springs (which
   join *mean* contact points) left open.

With ``plausible=True`` (the default) the session also keeps the results a user would
keep (issue #27, :mod:`.plausibility`): a switch unit holds every node of a repeated group
of either shape (a chair's four legs, even where its symmetry pairs front and back legs
separately), and the switch order is planned step by step (:meth:`BlendSession._plan`):
the next unit whose switch passes the attached, complete, interpenetration and standing
checks and closes its mutual contacts, else two of the candidate units regrouped into one
step, each tried with every placement. A weight whose prefix of the order fails shows a
passing prefix around it, a mixture rather than an input where it can (so switching stays
monotone in ``w``, :meth:`BlendSession._thresholds`). ``plausible=False`` is the synthesis
before that.

The target is first brought to the source's scale: uniform scaling by the ratio of
bounding-box diagonals, with the bounding boxes' bottom centres made to coincide (shapes
stand on the ground, Y up). ``w = 0`` reproduces the source exactly and ``w = 1`` the
target under that one similarity transform.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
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
ELONGATED = 3.0            # a node this many times longer than wide has a long axis to turn
TURN_DEGREES = (3.0, 45.0)  # long axes this far apart are turned towards each other (below: not worth
# a rotation; above: a different part, not the same part at another angle)
ANISOTROPY = 2.0           # per-axis scales stay within this factor of their geometric mean
# how the nodes of a blend are placed (BlendSession.layout); the plan tries them in this order
PLACEMENTS = ("moved", "snapped", "interpolated")
CLOSED_FRACTION = 0.001    # same-shape contacts the layout keeps within this fraction of the diagonal hold rigidly
ORDERS = ("middle", "ascending", "descending", "bottom-up", "top-down", "random")
# what the candidate search holds each prefix to ("ends" is a property of the session),
# cheapest first: the search stops at the first that fails
PLAN_CHECKS = ("complete", "standing", "interpenetration", "attached")
GAP_MEMO_LIMIT = 200_000    # mesh-gap answers a session keeps (about 100 bytes each)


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
    """One blended shape and how it was made.

    Node ``j`` (as its own shape placed it, in the blend frame) is moved by
    ``x -> diag(scales[j]) rotations[j] (x - c) + c + translations[j]``, ``c`` its
    bounding-box centre there (:meth:`BlendSession.origin`); metres.
    """

    shape: Shape
    from_target: np.ndarray          # (n,) bool per matched node
    rotations: np.ndarray            # (n, 3, 3)
    translations: np.ndarray         # (n, 3) metres
    springs: dict = field(default_factory=dict)
    seconds: float = 0.0
    scales: np.ndarray | None = None  # (n, 3) per world axis, after the rotation (None: all ones)

    def __post_init__(self):
        if self.scales is None:
            self.scales = np.ones((len(self.from_target), 3))

    @property
    def linear(self) -> np.ndarray:
        """(n, 3, 3) the linear part of each node's motion, ``diag(scales) @ rotations``."""
        return self.scales[:, :, None] * self.rotations


@dataclass
class Placement:
    """What :meth:`BlendSession.solve` found for one selection: each node's motion
    (``rotations`` (n,3,3), ``scales`` (n,3), ``translations`` (n,3) metres, see
    :class:`BlendResult`), the rigid assembly each node moves with (``body`` (n,)) and the
    solver's ``info``."""

    rotations: np.ndarray
    scales: np.ndarray
    translations: np.ndarray
    info: dict
    body: np.ndarray

    @property
    def linear(self) -> np.ndarray:
        return self.scales[:, :, None] * self.rotations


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
                 plausible: bool = True, candidates: int = 6, placement: str | None = None,
                 regroup: bool = True):
        if order not in ORDERS:
            raise ValueError(f"unknown order {order!r}: use one of {', '.join(ORDERS)}")
        if candidates < 1:
            raise ValueError(f"candidates must be at least 1, got {candidates}")
        self.source, self.target = source, target
        self.order, self.seed = order, seed
        self.plausible, self.candidates = bool(plausible), int(candidates)
        if placement is not None and placement not in PLACEMENTS:
            raise ValueError(f"unknown placement {placement!r}: use one of {', '.join(PLACEMENTS)}")
        # None: the plan tries every placement (in PLACEMENTS order); other selections are moved
        self.placements = PLACEMENTS if placement is None else (placement,)
        self.placement, self.regroup = self.placements[0], bool(regroup)
        # the placement the plan chose for each prefix of its order (selection bytes -> name)
        self._placement_of: dict[bytes, str] = {}
        self._threshold: np.ndarray | None = None
        self.plan: dict = {}
        self.iterations, self.omega, self.close_gaps = iterations, omega, close_gaps
        self._geometry: dict = {}
        # mesh_gap's answers by the two nodes' exact placements: the gap pass measures each
        # contact again every round, and the plan's candidates place most nodes alike
        self._gaps: dict = {}
        # called with (units switched so far, units in all) after each step of the plan,
        # which takes up to a minute on detailed pairs (a progress bar, a status line):
        # :meth:`reporting_plan`
        self.plan_progress = None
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
        self.src_box = _node_boxes(source, src_nodes)
        self.tgt_box = self.to_blend(_node_boxes(target, tgt_nodes))  # a positive scale keeps lo <= hi
        self._centres = (self.src_box.mean(1), self.tgt_box.mean(1))  # (n, 3) each: :meth:`origin`
        self.src_axis, self.src_elongation = _node_axes(source, src_nodes)
        self.tgt_axis, self.tgt_elongation = _node_axes(target, tgt_nodes)
        # long axes point the same way, so turning one towards the other takes the short way
        flip = np.sum(self.src_axis * self.tgt_axis, axis=1) < 0
        self.tgt_axis[flip] *= -1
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

    def origin(self, j: int, from_target: bool) -> np.ndarray:
        """(3,) the point node ``j`` turns and scales about: its bounding-box centre as its
        own shape placed it (blend frame, metres)."""
        return self._centres[int(bool(from_target))][j]

    def origins(self, sel: np.ndarray) -> np.ndarray:
        """(n, 3) :meth:`origin` of every node of selection ``sel``."""
        return np.where(np.asarray(sel, bool)[:, None], self._centres[1], self._centres[0])

    # ---------------------------------------------------------------- layout
    def layout(self, sel: np.ndarray, placement: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each node of selection ``sel`` starts: (rotations (n,3,3), scales (n,3),
        translations (n,3) metres), as in :class:`BlendResult`.

        ``placement`` (default: the one the plan chose for this selection, else the
        session's first, :data:`PLACEMENTS`):

        - ``"moved"``: no rotation or scaling; each node's centre moves ``f`` (or ``1 - f``)
          of the way to its match's, ``f`` the share of nodes from the target (the synthesis
          before #27).
        - ``"interpolated"``: the blend's layout is the interpolation of the two matched
          layouts: node ``j``'s box is ``(1 - f)`` times the source node's box plus ``f``
          times the target node's, and whichever shape the node comes from is fitted into
          that box.
        - ``"snapped"``: the layout of the shape most nodes come from (the source up to
          ``f = 0.5``): its nodes stay, and each incoming node is fitted into the box of the
          node it replaces. A target leg that replaces a shorter source leg so reaches the
          floor and the seat the source leg reached.

        Fitting into a box: an elongated node (a leg, a post, a rail) first turns its long
        axis to the box's (the interpolated long axis of the two matched nodes, or the
        replaced node's: the line between its contacts at either end), then it is scaled
        per axis (within a factor :data:`ANISOTROPY` of uniform) and centred in the box.
        """
        sel = np.asarray(sel, bool)
        placement = self.placement_for(sel) if placement is None else placement
        n = self.n
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        f = float(sel.mean())
        if placement == "moved":
            start = np.where(sel[:, None], self.tgt_center + (1 - f) * (self.src_center - self.tgt_center),
                             self.src_center + f * (self.tgt_center - self.src_center))
            return R, np.ones((n, 3)), start - np.where(sel[:, None], self.tgt_center, self.src_center)
        if placement == "snapped":
            f = 0.0 if f <= 0.5 else 1.0
        box = (1 - f) * self.src_box + f * self.tgt_box
        centre, extent = box.mean(1), box[:, 1] - box[:, 0]
        own_box = np.where(sel[:, None, None], self.tgt_box, self.src_box)
        own_extent = own_box[:, 1] - own_box[:, 0]
        # turn elongated nodes' long axes towards the interpolated axis
        cos = np.clip(np.sum(self.src_axis * self.tgt_axis, axis=1), -1.0, 1.0)
        angle = np.degrees(np.arccos(cos))
        turn = ((np.minimum(self.src_elongation, self.tgt_elongation) >= ELONGATED)
                & (angle > TURN_DEGREES[0]) & (angle < TURN_DEGREES[1]))
        if turn.any():
            goal = (1 - f) * self.src_axis[turn] + f * self.tgt_axis[turn]
            goal /= np.linalg.norm(goal, axis=1, keepdims=True)
            own_axis = np.where(sel[turn, None], self.tgt_axis[turn], self.src_axis[turn])
            R[turn] = _rotations_between(own_axis, goal)
        # the turned node's box (of its turned box), then per-axis scales into the new box
        turned_extent = np.einsum("nij,nj->ni", np.abs(R), own_extent)
        thin = turned_extent < 1e-3 * self.source.diagonal
        scales = extent / np.maximum(turned_extent, 1e-300)
        logs = np.where(thin, 0.0, np.log(np.maximum(scales, 1e-300)))
        counted = np.maximum((~thin).sum(1), 1)
        mean_scale = np.exp(logs.sum(1) / counted)
        mean_scale[(~thin).sum(1) == 0] = 1.0
        scales = np.where(thin, mean_scale[:, None], scales)
        scales = np.clip(scales, mean_scale[:, None] / ANISOTROPY, mean_scale[:, None] * ANISOTROPY)
        return R, scales, centre - own_box.mean(1)

    def placement_for(self, sel: np.ndarray) -> str:
        """How selection ``sel`` is placed (:meth:`layout`): as the plan chose, else the
        session's first placement."""
        return self._placement_of.get(np.asarray(sel, bool).tobytes(), self.placement)

    def place(self, j: int, from_target: bool, points: np.ndarray, linear: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``points`` (k, 3) of node ``j`` (as its shape placed them, blend frame) moved by
        ``x -> linear (x - origin) + origin + t``."""
        c = self.origin(j, from_target)
        return (np.asarray(points, dtype=np.float64) - c) @ np.asarray(linear).T + c + t

    @contextmanager
    def reporting_plan(self, progress):
        """Within the block, the plan (made on first use of the weights) calls
        ``progress(units switched so far, units in all)`` after each of its steps."""
        self.plan_progress = progress
        try:
            yield self
        finally:
            self.plan_progress = None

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
        """Choose the switch order step by step. A step is the first of these that passes
        :data:`PLAN_CHECKS` and closes every mutual contact within 0.5 % of the diagonal
        (the spec's contact guarantee): one of the next ``candidates`` units (in the
        requested order), else two of them regrouped into one step (units that only fit
        together: a seat and its legs; not with ``regroup=False``); each tried with each of
        the session's placements in turn (:meth:`layout`). Where none passes, the next unit
        is switched and its prefix marked failing. A candidate is rejected at the first
        check it fails (``self.plan["rejected_by"]`` counts it there): most fail, and a
        large model's full verdict costs seconds.

        Returns the order and, per prefix length 0..U, whether that prefix passed (the
        empty and the full prefix are the inputs themselves).
        """
        t0 = time.perf_counter()
        remaining, chosen, passing = list(sequence), [], [True]
        sel = np.zeros(self.n, bool)
        tried, failed_trials, rejected, regrouped, placed = 0, 0, {}, 0, {}
        while remaining:
            pick, ok, placement = [remaining[0]], True, self.placement
            if len(remaining) > 1:
                ok = False
                head = remaining[: self.candidates]
                options = [[u] for u in head] + ([[u, v] for i, u in enumerate(head) for v in head[i + 1:]]
                                                 if self.regroup else [])
                for units in options:
                    trial_sel = sel | np.isin(self.units, units)
                    for placement in self.placements:
                        trial = self.instantiate(trial_sel, placement)
                        verdict = check_blend(self, trial, PLAN_CHECKS, first_failure=True)
                        open_contact = verdict.passed and _has_open_contact(self, trial, self.contact_gap_limit)
                        tried += 1
                        if verdict.passed and not open_contact:
                            pick, ok = units, True
                            break
                        failed_trials += 1
                        for name in verdict.failed + (["contact_gap"] if open_contact else []):
                            rejected[name] = rejected.get(name, 0) + 1
                    if ok:
                        break
                if not ok:
                    pick, placement = [remaining[0]], self.placement
            for k, u in enumerate(pick):
                remaining.remove(u)
                chosen.append(u)
                sel |= self.units == u
                # a regrouped unit's own prefix did not pass by itself
                passing.append(ok and k == len(pick) - 1)
            self._placement_of[sel.tobytes()] = placement
            regrouped += ok and len(pick) > 1
            if self.plan_progress is not None:
                self.plan_progress(len(chosen), len(sequence))
            if ok and remaining:
                placed[placement] = placed.get(placement, 0) + 1
        self.plan = {"candidates_checked": tried, "candidates_rejected": failed_trials, "rejected_by": rejected, "regrouped_steps": regrouped,
                     "placements": placed, "failing_prefixes": [k for k, ok in enumerate(passing) if not ok],
                     "seconds": round(time.perf_counter() - t0, 4)}
        return chosen, passing

    def _thresholds(self, sequence: list[int], passing: list[bool]) -> np.ndarray:
        """(n,) switch weights from a unit order and which of its prefixes passed.

        Prefix ``k`` (the first ``k`` of the ``U`` units) covers ``c_k`` of the nodes. Only
        passing prefixes are shown: one that follows passing ones directly is shown from
        ``w = c_k``. Across a run of failing prefixes between two passing ones ``a < b``, a
        mixture is preferred to an input: after the source (``a = 0``) the mixture ``b`` is
        shown from where the run starts, ``c_{a+1}``; before the target (``b = U``) the
        mixture ``a`` is kept to the end of the run; between two mixtures (or the two inputs)
        the weights show the nearer one, ``b`` from ``(c_a + c_b) / 2``. Monotone in ``w``;
        the empty and the full prefix always pass.
        """
        n_units = int(self.units.max()) + 1
        counts = np.bincount(self.units, minlength=n_units)
        cumulative = np.concatenate([[0.0], np.cumsum(counts[sequence]) / self.n])
        last = len(passing) - 1
        shown_from = cumulative.copy()
        previous = 0
        for k in range(1, len(passing)):
            if passing[k]:
                if k - previous > 1:  # failing prefixes in between
                    if previous == 0 and k < last:
                        shown_from[k] = cumulative[1]
                    elif not (previous > 0 and k == last):
                        shown_from[k] = 0.5 * (cumulative[previous] + cumulative[k])
                previous = k
        unit_threshold = np.empty(n_units)
        for i, u in enumerate(sequence):
            k = i + 1
            while not passing[k]:  # the full prefix always passes
                k += 1
            unit_threshold[u] = shown_from[k]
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

    def solve(self, sel: np.ndarray, placement: str | None = None) -> Placement:
        """Each node's motion for selection ``sel``: the :meth:`layout`, then contacts enforced.

        Nodes that their own shape's contacts hold together, and that the layout keeps
        together (within :data:`CLOSED_FRACTION` of the diagonal; for ``"moved"``: all
        of them), form one rigid *assembly*: those contacts already hold and must keep
        holding. Every other contact wish is a zero-length spring between assemblies; they
        are masses weighted by area (big ones move less). Jacobi relaxation with
        over-relaxation moves each assembly by the weighted mean pull of its springs until
        they are shorter than 1e-5 of the diagonal, or stop shortening (conflicting wishes
        settle at a compromise).
        """
        sel = np.asarray(sel, bool)
        placement = self.placement_for(sel) if placement is None else placement
        R, scales, shift = self.layout(sel, placement)
        linear = scales[:, :, None] * R
        origin = self.origins(sel)
        springs = self._springs(sel)
        area = np.maximum(np.where(sel, self.tgt_area, self.src_area), 1e-12)
        # contact points where the layout puts them
        pa = np.einsum("kij,kj->ki", linear[springs.a], springs.pa - origin[springs.a]) + origin[springs.a]
        pb = springs.pb.copy()
        known = ~np.isnan(pb[:, 0])
        pb[known] = (np.einsum("kij,kj->ki", linear[springs.b[known]], pb[known] - origin[springs.b[known]])
                     + origin[springs.b[known]])
        if placement != "moved":
            offset, start = shift, np.zeros_like(shift)
            pa, pb = pa + shift[springs.a], pb + shift[springs.b]
            closed = np.zeros(springs.count, bool)
            closed[known] = np.linalg.norm(pb[known] - pa[known], axis=1) <= CLOSED_FRACTION * self.source.diagonal
        else:
            offset, start, closed = np.zeros_like(shift), shift, np.ones(springs.count, bool)
        same = springs.mutual & (sel[springs.a] == sel[springs.b]) & closed
        body = _components(self.n, np.stack([springs.a[same], springs.b[same]], axis=1))
        n_body = int(body.max()) + 1
        body_area = np.bincount(body, weights=area, minlength=n_body)
        # an assembly starts at the area-weighted mean of its nodes' start shifts (kept rigid)
        Tb = np.stack([np.bincount(body, weights=area * start[:, k], minlength=n_body) for k in range(3)], 1)
        Tb /= body_area[:, None]
        between = body[springs.a] != body[springs.b]
        mutual_all = _components(self.n, np.stack([springs.a[springs.mutual], springs.b[springs.mutual]], axis=1))
        # one-sided wishes only where mutual contacts do not already hold the two together
        kept = between & (springs.mutual | (mutual_all[springs.a] != mutual_all[springs.b]))
        info = {"assemblies": n_body, "springs": int(kept.sum()), "mutual": int((kept & springs.mutual).sum()),
                "one_sided": int((kept & ~springs.mutual).sum()), "iterations": 0, "residual": 0.0,
                "turned": int((np.abs(R - np.eye(3)).sum((1, 2)) > 1e-12).sum())}

        def placement(T):
            return Placement(R, scales, offset + T[body], info, body)

        if not kept.any():
            return placement(Tb)
        a, b, pa, pb = springs.a[kept], springs.b[kept], pa[kept], pb[kept]
        for i in np.flatnonzero(np.isnan(pb[:, 0])):
            j, k = int(a[i]), int(b[i])
            pb[i] = self._nearest_point(k, bool(sel[k]), pa[i] + Tb[body[j]] - Tb[body[k]], linear[k], offset[k])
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
        return placement(Tb)

    def _nearest_point(self, node: int, from_target: bool, p: np.ndarray, linear: np.ndarray,
                       t: np.ndarray) -> np.ndarray:
        """The sample of ``node``, placed by ``x -> linear (x - origin) + origin + t``, nearest to ``p``."""
        analysis = self.target if from_target else self.source
        parts = self.tgt_nodes[node] if from_target else self.src_nodes[node]
        pts = np.concatenate([analysis.samples.of_part(i) for i in parts])
        if from_target:
            pts = self.to_blend(pts)
        pts = self.place(node, from_target, pts, linear, t)
        return pts[np.argmin(np.linalg.norm(pts - p, axis=1))]

    # ---------------------------------------------------------------- results
    def blend(self, w: float) -> BlendResult:
        return self.instantiate(self.selection(w))

    def brush(self, nodes, base: np.ndarray | None = None) -> BlendResult:
        return self.instantiate(self.brush_selection(nodes, base))

    def instantiate(self, sel: np.ndarray, placement: str | None = None) -> BlendResult:
        """The blend of selection ``sel`` ((n,) True: node from the target); ``placement``:
        see :meth:`layout`."""
        t0 = time.perf_counter()
        sel = np.asarray(sel, dtype=bool)
        R, scales = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy(), np.ones((self.n, 3))
        if sel.all() or not sel.any():  # the target or the source itself, in the blend frame
            t, info = np.zeros((self.n, 3)), {}
        else:
            placed = self.solve(sel, placement)
            R, scales, t, info = placed.rotations, placed.scales, placed.translations, placed.info
            if self.close_gaps:
                t1 = time.perf_counter()
                t, moves = self._close_gaps(sel, t, placed.linear, placed.body)
                info = {**info, "gap_closing_moves": moves, "gap_closing_s": round(time.perf_counter() - t1, 4)}
        seconds = time.perf_counter() - t0
        return BlendResult(self._assemble(sel, R, t, scales), sel, R, t, info, seconds, scales)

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

    def placed_geometry(self, j: int, from_target: bool, linear: np.ndarray | None, t: np.ndarray):
        """(vertices, faces, probes) of node ``j`` moved by ``x -> linear (x - origin) + origin + t``
        (``linear`` None: the identity)."""
        V, F, Q = self.node_geometry(j, from_target)
        if linear is None or np.array_equal(linear, np.eye(3)):
            return V + t, F, Q + t
        return self.place(j, from_target, V, linear, t), F, self.place(j, from_target, Q, linear, t)

    def mesh_gap(self, sel: np.ndarray, T: np.ndarray, a: int, b: int, linear: np.ndarray | None = None):
        """Mesh-to-mesh gap between placed nodes ``a`` and ``b``: (distance, point on a, point on b).

        ``T`` (n, 3) and ``linear`` (n, 3, 3, None: identities) are the nodes' motions
        (:class:`BlendResult`).

        Only the probes of one node inside the other's box (grown by the 0.5 % contact
        tolerance) and the triangles near them are compared, so a contact between two
        detailed nodes costs its contact region, not their whole meshes. Nodes farther apart
        than the tolerance report the gap between their closest probes. Answers are kept by
        the two nodes' exact placements: the gap pass measures its contacts again each round,
        and the plan's candidates place most nodes alike.
        """
        key = (a, b, bool(sel[a]), bool(sel[b]), T[a].tobytes(), T[b].tobytes(),
               None if linear is None else linear[a].tobytes(), None if linear is None else linear[b].tobytes())
        if key in self._gaps:
            d, pa, pb = self._gaps[key]
            return d, pa.copy(), pb.copy()
        if len(self._gaps) >= GAP_MEMO_LIMIT:
            self._gaps.clear()
        best = self._measure_gap(sel, T, a, b, linear)
        self._gaps[key] = (best[0], best[1].copy(), best[2].copy())
        return best

    def _measure_gap(self, sel: np.ndarray, T: np.ndarray, a: int, b: int, linear: np.ndarray | None):
        margin = 0.005 * self.source.diagonal
        geo = {j: self.placed_geometry(j, sel[j], None if linear is None else linear[j], T[j]) for j in (a, b)}
        best = (np.inf, None, None)
        for p, q in ((a, b), (b, a)):
            _, _, probes = geo[p]
            verts, Fq, _ = geo[q]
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
            Qa, Qb = geo[a][2], geo[b][2]
            d, j = cKDTree(Qb).query(Qa)
            i = int(np.argmin(d))
            best = (float(d[i]), Qa[i], Qb[j[i]])
        return best

    def _close_gaps(self, sel: np.ndarray, T: np.ndarray, linear: np.ndarray, assembly: np.ndarray,
                    rounds: int = 4):
        """Close, on the meshes, the mutual contacts the springs left open.

        Springs join mean contact points, which can lie off a surface (a split or bent
        patch), so a closed spring is not always a closed contact. Each open mutual contact
        between the two shapes moves the lighter side's rigid ``assembly`` (the nodes its
        own shape's contacts hold to it, :meth:`solve`) by the mesh-to-mesh gap vector.
        """
        T = T.copy()
        springs = self._springs(sel)
        m = springs.mutual
        cross = m & (sel[springs.a] != sel[springs.b])
        area = np.where(sel, self.tgt_area, self.src_area)
        assembly_area = np.bincount(assembly, weights=area)
        limit = 0.001 * self.source.diagonal
        moves = 0
        pairs = list(zip(springs.a[cross].tolist(), springs.b[cross].tolist()))
        for _ in range(rounds):
            changed = False
            for a, b in pairs:
                gap, qa, qb = self.mesh_gap(sel, T, a, b, linear)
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

    def _assemble(self, sel: np.ndarray, R: np.ndarray, t: np.ndarray, scales: np.ndarray | None = None) -> Shape:
        materials = list(self.source.materials) + list(self.target.materials)
        offset = len(self.source.materials)
        parts = []
        for j in range(self.n):
            from_t = bool(sel[j])
            analysis = self.target if from_t else self.source
            linear = R[j] if scales is None else scales[j][:, None] * R[j]
            moved = not (np.array_equal(linear, np.eye(3)) and not t[j].any())
            for i in (self.tgt_nodes[j] if from_t else self.src_nodes[j]):
                p = analysis.parts[i]
                v = self.to_blend(p.vertices) if from_t else p.vertices
                if moved:  # an unmoved node keeps its vertices exactly
                    v = self.place(j, from_t, v, linear, t[j])
                parts.append(Part(f"{'target' if from_t else 'source'}/{p.name}", v, p.faces,
                                  p.material + (offset if from_t else 0), p.node))
        name = f"{self.source.name}+{self.target.name}"
        return Shape(name, parts, materials, None, [])


def _mutual_gaps(session: "BlendSession", result: BlendResult):
    """The mesh-to-mesh gap of each mutual contact of ``result`` (metres), one at a time."""
    springs = session._springs(result.from_target)
    for a, b in zip(springs.a[springs.mutual].tolist(), springs.b[springs.mutual].tolist()):
        yield session.mesh_gap(result.from_target, result.translations, a, b, result.linear)[0]


def contact_gaps(session: "BlendSession", result: BlendResult) -> np.ndarray:
    """(K,) mesh-to-mesh gap of every mutual contact of ``result`` (metres).

    Measured on the placed meshes, not on the springs: from each node's samples and
    vertices to the other node's triangles, both ways.
    """
    return np.asarray(list(_mutual_gaps(session, result)))


def _has_open_contact(session: "BlendSession", result: BlendResult, limit: float) -> bool:
    """Whether some mutual contact of ``result`` is open wider than ``limit`` metres (the
    first such contact settles it)."""
    return any(gap > limit for gap in _mutual_gaps(session, result))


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


def _node_boxes(analysis: ShapeAnalysis, nodes: list[list[int]]) -> np.ndarray:
    """(n, 2, 3) bounding box (lo, hi) of each node's vertices, in its shape's frame (metres)."""
    lo = np.array([p.vertices.min(0) if len(p.vertices) else np.zeros(3) for p in analysis.parts])
    hi = np.array([p.vertices.max(0) if len(p.vertices) else np.zeros(3) for p in analysis.parts])
    return np.stack([np.stack([lo[ids].min(0), hi[ids].max(0)]) for ids in nodes])


def _node_axes(analysis: ShapeAnalysis, nodes: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) unit long axis of each node's samples and (n,) how many times longer than wide
    it is (ratio of the first two standard deviations along its principal axes)."""
    axes, ratio = np.zeros((len(nodes), 3)), np.ones(len(nodes))
    for j, ids in enumerate(nodes):
        pts = np.concatenate([analysis.samples.of_part(i) for i in ids])
        if len(pts) < 3:
            axes[j] = (0.0, 1.0, 0.0)
            continue
        evals, evecs = np.linalg.eigh(np.cov(pts.T))
        axes[j] = evecs[:, 2]
        ratio[j] = np.sqrt(max(evals[2], 0.0) / max(evals[1], 1e-300))
    return axes, ratio


def _rotations_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(k, 3, 3) the smallest rotations taking unit vectors ``u`` (k, 3) to ``v`` (k, 3)
    (Rodrigues; the vectors are less than 90 degrees apart here)."""
    axis = np.cross(u, v)
    sin = np.linalg.norm(axis, axis=1)
    cos = np.sum(u * v, axis=1)
    k = axis / np.maximum(sin, 1e-300)[:, None]
    K = np.zeros((len(u), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + sin[:, None, None] * K + (1 - cos)[:, None, None] * (K @ K)


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    """(n,) connected-component label of each node under the given pairs."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]
