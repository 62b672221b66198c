"""Shape matching (thesis Algorithm 1): rebuild the target's hierarchy to mirror the source's.

Level by level, every matched (source node, target node) pair is split the way the source
hierarchy splits the source node: each target part goes to the child whose source
counterpart is nearest in the parent's local frame; children left without target parts
are dropped and their source parts merged into the nearest remaining sibling; target
children are then made contact-connected without changing the node count. The result is
a one-to-one node correspondence on every level.

Local frames: the thesis uses each node's eigen-transformation ``p' = S R (p - c)``. The
corpus is consistently aligned (a prerequisite of the thesis and the spec), so we keep
``R`` as the world axes and use only the centre and per-axis spreads: PCA axes of two
different shapes can swap or flip (a tall chair and a wide bench), which would match a
leg to an armrest. Spreads come from per-part sample moments, so a node's frame costs a
sum, not a new PCA.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..analysis.pipeline import ShapeAnalysis


@dataclass
class PartMoments:
    """Per-part sample moments, so any group's centre and spread is a sum.

    Attributes
    ----------
    count : (P,) samples per part
    first : (P, 3) sum of sample positions
    second : (P, 3) sum of squared sample coordinates (per axis)
    area : (P,) surface areas
    """

    count: np.ndarray
    first: np.ndarray
    second: np.ndarray
    area: np.ndarray

    @classmethod
    def of(cls, analysis: ShapeAnalysis) -> "PartMoments":
        s = analysis.samples
        n = len(analysis.parts)
        count = np.bincount(s.part, minlength=n).astype(np.float64)
        first = np.stack([np.bincount(s.part, weights=s.points[:, k], minlength=n) for k in range(3)], axis=1)
        second = np.stack([np.bincount(s.part, weights=s.points[:, k] ** 2, minlength=n) for k in range(3)], axis=1)
        return cls(count, first, second, np.asarray(analysis.areas, dtype=np.float64))

    def frame(self, parts) -> tuple[np.ndarray, np.ndarray]:
        """(centre (3,), spread (3,)) of the samples of ``parts``."""
        parts = np.asarray(parts, dtype=np.int64)
        n = max(self.count[parts].sum(), 1.0)
        mean = self.first[parts].sum(0) / n
        var = np.maximum(self.second[parts].sum(0) / n - mean ** 2, 0.0)
        return mean, np.sqrt(var)


@dataclass
class Matching:
    """One-to-one node correspondence between a source and a target, on every level.

    ``source[k][j]`` and ``target[k][j]`` are the part lists of matched node ``j`` on level
    ``k``; ``parent[k][j]`` is its parent's index on level ``k - 1`` (-1 on level 0).
    """

    source_name: str
    target_name: str
    source: list[list[list[int]]]
    target: list[list[list[int]]]
    parent: list[list[int]]
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def depth(self) -> int:
        return len(self.source)

    @property
    def finest(self) -> tuple[list[list[int]], list[list[int]]]:
        return self.source[-1], self.target[-1]

    def to_dict(self) -> dict:
        return {"source_name": self.source_name, "target_name": self.target_name, "source": self.source,
                "target": self.target, "parent": self.parent, "seconds": self.seconds, "notes": self.notes}

    @classmethod
    def from_dict(cls, d: dict) -> "Matching":
        return cls(d["source_name"], d["target_name"], d["source"], d["target"], d["parent"],
                   d.get("seconds", 0.0), d.get("notes", []))


def _local(points: np.ndarray, frame: tuple[np.ndarray, np.ndarray], floor: float) -> np.ndarray:
    centre, spread = frame
    return (np.asarray(points) - centre) / np.maximum(spread, floor)


def match_shapes(source: ShapeAnalysis, target: ShapeAnalysis, target_centers: np.ndarray | None = None,
                 target_moments: PartMoments | None = None) -> Matching:
    """Match ``target`` onto ``source``'s hierarchy (thesis Algorithm 1).

    Parameters
    ----------
    source, target : analysed shapes
    target_centers : (Pt, 3) target part centres in the frame the blend uses (default:
        the target's own; the frames are scale-invariant, so this only matters for
        readability)
    target_moments : PartMoments of the target in that frame (default: from ``target``)
    """
    t0 = time.perf_counter()
    sm = PartMoments.of(source)
    tm = target_moments or PartMoments.of(target)
    t_centers = target.centers if target_centers is None else np.asarray(target_centers)
    t_adj = _neighbours(target)
    s_mirror, t_mirror = _Mirror.of(source), _Mirror.of(target)
    floor_s = 1e-3 * source.diagonal
    floor_t = 1e-3 * target.diagonal

    src_levels = [[list(range(len(source.parts)))]]
    tgt_levels = [[list(range(len(target.parts)))]]
    parents = [[-1]]
    notes: list[str] = []
    hierarchy = source.hierarchy
    for k in range(1, hierarchy.depth):
        original = [set(n.parts) for n in hierarchy.level(k)]
        new_s, new_t, new_p = [], [], []
        for p, (sp, tp) in enumerate(zip(src_levels[-1], tgt_levels[-1])):
            sp_set = set(sp)
            children = [sorted(c) for c in original if c <= sp_set]
            covered = sum(len(c) for c in children)
            if covered != len(sp):  # cannot happen with a nested hierarchy; keep it whole
                children = [sorted(sp)]
            if len(children) == 1 or len(tp) == 0:
                new_s.append(sorted(sp)), new_t.append(sorted(tp)), new_p.append(p)
                continue
            fs, ft = sm.frame(sp), tm.frame(tp)
            child_pos = np.stack([_local(sm.frame(c)[0], fs, floor_s) for c in children])
            part_pos = _local(t_centers[tp], ft, floor_t)
            d = np.linalg.norm(part_pos[:, None] - child_pos[None], axis=2)
            child_mirror = s_mirror.of_sets(children)
            assign = _assign_symmetric(d, tp, child_mirror, t_mirror)
            t_children = [[tp[i] for i in np.flatnonzero(assign == j)] for j in range(len(children))]
            children, t_children = _merge_empty(children, t_children, child_pos, child_mirror)
            t_children = _connect_keeping_count(t_children, t_adj, tm.area, t_centers, t_mirror)
            for c, t in zip(children, t_children):
                new_s.append(sorted(c)), new_t.append(sorted(t)), new_p.append(p)
        src_levels.append(new_s)
        tgt_levels.append(new_t)
        parents.append(new_p)
    return Matching(source.name, target.name, src_levels, tgt_levels, parents,
                    seconds=time.perf_counter() - t0, notes=notes)


class _Mirror:
    """A shape's dominant reflection as a map on parts (identity-free when it has none).

    Matching uses it to keep choices mirror-consistent: geometric ties between mirror-image
    siblings would otherwise be broken by index, on one side only.
    """

    def __init__(self, part_map: np.ndarray | None):
        self.map = part_map

    @classmethod
    def of(cls, a: ShapeAnalysis) -> "_Mirror":
        sym = a.hierarchy.nodes[0].symmetry
        if sym.kind != "reflection" or len(sym.part_map) != len(a.parts):
            return cls(None)
        return cls(np.asarray(sym.part_map, dtype=np.int64))

    def part(self, i: int) -> int:
        return -1 if self.map is None else int(self.map[i])

    def of_sets(self, sets: list[list[int]]) -> list[int]:
        """Index of the set each set mirrors onto (itself when self-symmetric), else -1."""
        if self.map is None:
            return [-1] * len(sets)
        key = {frozenset(c): j for j, c in enumerate(sets)}
        out = []
        for c in sets:
            img = [int(self.map[p]) for p in c]
            out.append(key.get(frozenset(img), -1) if min(img) >= 0 else -1)
        return out


def _assign_symmetric(d: np.ndarray, tp: list[int], child_mirror: list[int], t_mirror: _Mirror) -> np.ndarray:
    """Nearest child per target part, kept consistent with both shapes' mirrors.

    A target part on its shape's mirror plane goes to the nearest child on the source's
    mirror plane (if any); of a mirror pair of target parts, the second goes to the mirror
    image of the first one's child.
    """
    assign = np.argmin(d, axis=1)
    self_sym = [j for j, m in enumerate(child_mirror) if m == j]
    if t_mirror.map is None or all(m < 0 for m in child_mirror):
        return assign
    row = {q: i for i, q in enumerate(tp)}
    done = set()
    for i, q in enumerate(tp):
        q2 = t_mirror.part(q)
        if q2 == q:
            if self_sym:
                assign[i] = self_sym[int(np.argmin(d[i, self_sym]))]
        elif q2 in row and q not in done:
            i2 = row[q2]
            # the pair goes to a mirror pair of children: take the better-fitting orientation
            c1, c2 = int(assign[i]), int(assign[i2])
            m1, m2 = child_mirror[c1], child_mirror[c2]
            cost1 = d[i, c1] + (d[i2, m1] if m1 >= 0 else np.inf)
            cost2 = d[i2, c2] + (d[i, m2] if m2 >= 0 else np.inf)
            if np.isfinite(min(cost1, cost2)):
                if cost1 <= cost2:
                    assign[i2] = m1
                else:
                    assign[i] = m2
            done.update((q, q2))
    return assign


def _merge_empty(children, t_children, child_pos, child_mirror):
    """Merge source children that got no target part into their nearest non-empty sibling.

    Self-symmetric children prefer self-symmetric siblings, and a mirror pair of empty
    children merges into a mirror pair of siblings, so merges keep the source's symmetry.
    """
    n = len(children)
    children = [list(c) for c in children]
    alive = [len(t) > 0 for t in t_children]
    if not any(alive):
        return [sorted(sum(children, []))], [sorted(sum(t_children, []))]
    dest = {}
    for e in range(n):
        if alive[e] or e in dest:
            continue
        cands = [j for j in range(n) if alive[j]]
        if child_mirror[e] == e:
            self_sym = [j for j in cands if child_mirror[j] == j]
            cands = self_sym or cands
        m = min(cands, key=lambda j: (round(float(np.linalg.norm(child_pos[j] - child_pos[e])), 9), j))
        dest[e] = m
        e2 = child_mirror[e]
        if e2 >= 0 and e2 != e and not alive[e2] and e2 not in dest:
            m2 = child_mirror[m]
            dest[e2] = m2 if m2 >= 0 and alive[m2] else m
    for e, m in dest.items():
        children[m].extend(children[e])
    keep = [j for j in range(n) if alive[j]]
    return [sorted(children[j]) for j in keep], [t_children[j] for j in keep]


def _neighbours(a: ShapeAnalysis) -> list[set[int]]:
    """Each part's contact neighbours (both directions of ``a.adjacency``)."""
    out: list[set[int]] = [set() for _ in a.parts]
    for i, j in np.asarray(a.adjacency, dtype=np.int64).reshape(-1, 2).tolist():
        if i != j:
            out[i].add(j)
            out[j].add(i)
    return out


def _components(idx: list[int], neighbours: list[set[int]]) -> tuple[int, np.ndarray]:
    """(count, (len(idx),) label) of the contact-connected pieces of the parts ``idx``: the
    labels of ``scipy.sparse.csgraph.connected_components`` on their subgraph (numbered in
    the order of each piece's first part in ``idx``), without building it (matching asks
    this of hundreds of small sets)."""
    pos = {q: k for k, q in enumerate(idx)}
    label = np.full(len(idx), -1, np.int64)
    n = 0
    for start in range(len(idx)):
        if label[start] >= 0:
            continue
        label[start] = n
        stack = [idx[start]]
        while stack:
            for q in neighbours[stack.pop()]:
                k = pos.get(q)
                if k is not None and label[k] < 0:
                    label[k] = n
                    stack.append(q)
        n += 1
    return n, label


def _connect_keeping_count(children: list[list[int]], neighbours: list[set[int]], area: np.ndarray,
                           centers: np.ndarray, mirror: "_Mirror | None" = None) -> list[list[int]]:
    """Make each target child contact-connected without changing how many there are.

    Each child keeps its largest connected piece; other pieces join the smallest sibling
    they touch (else the sibling with the nearest centre), repeatedly, as in the analysis
    but never creating a node (thesis: the count is fixed during matching).
    """
    if len(children) < 2:
        return children
    owner = {p: j for j, c in enumerate(children) for p in c}
    members = [list(c) for c in children]
    for j, c in enumerate(children):
        if len(c) < 2:
            continue
        idx = np.asarray(c)
        n_comp, label = _components(list(c), neighbours)
        if n_comp == 1:
            continue
        sizes = np.bincount(label, weights=area[idx], minlength=n_comp)
        keep = int(np.argmax(sizes))
        for comp in range(n_comp):
            if comp == keep:
                continue
            piece = idx[label == comp].tolist()
            touching = {owner[q] for p in piece for q in neighbours[p] if q in owner and owner[q] != j}
            piece_c = centers[piece].mean(0)
            self_sym = mirror is not None and mirror.map is not None and sorted(mirror.part(q) for q in piece) == sorted(piece)
            if touching:
                # smallest touching sibling; equal sizes (mirror images) are told apart by
                # distance, and a self-symmetric piece prefers a self-symmetric sibling
                def rank(t, self_sym=self_sym, piece_c=piece_c):
                    sib_sym = mirror is not None and mirror.map is not None and \
                        sorted(mirror.part(q) for q in members[t]) == sorted(members[t])
                    return (round(float(area[members[t]].sum()), 12), not (self_sym and sib_sym),
                            round(float(np.linalg.norm(centers[members[t]].mean(0) - piece_c)), 9), t)
                dest = min(touching, key=rank)
            else:
                pc = centers[piece].mean(0)
                others = [t for t in range(len(members)) if t != j]
                dest = min(others, key=lambda t: (float(np.linalg.norm(centers[members[t]].mean(0) - pc)), t))
            for q in piece:
                members[j].remove(q)
                members[dest].append(q)
                owner[q] = dest
    return members
