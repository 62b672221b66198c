"""Symmetry-aware part hierarchy with contact-connected nodes (thesis section 5.2.1).

Level 0 is one root node holding every part. Each level splits every node of the previous
one in two along its symmetry plane (a third child takes parts whose centre lies on the
plane), else along the node's own PCA planes x=0, y=0, z=0; a node that cannot be split has
one child. Symmetry is re-detected per child. After each level the nodes are made
contact-connected: *separate* each node into connected groups of parts, then *merge* all but
the largest back into a touching kept node, so the level keeps its node count — except that
groups within 95 % of the smallest kept node's area are kept too (equal limbs stay apart).

Every node records its symmetric partner on its level (the node an ancestor's symmetry maps
it onto) and a symmetry group id: blending switches a group's nodes together.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..geometry.frames import PCAFrame, pca_frame
from .symmetry import Symmetry, SymmetrySettings, detect_symmetry


@dataclass
class Node:
    """One hierarchy node: a set of parts on one level."""

    id: int
    level: int
    parts: list[int]
    parent: int = -1
    children: list[int] = field(default_factory=list)
    frame: PCAFrame | None = None
    area: float = 0.0
    symmetry: Symmetry = field(default_factory=Symmetry)
    partner: int = -1
    group: int = -1

    def to_dict(self) -> dict:
        return {"id": self.id, "level": self.level, "parts": list(map(int, self.parts)),
                "parent": self.parent, "children": list(self.children),
                "frame": self.frame.to_dict() if self.frame else None, "area": self.area,
                "symmetry": self.symmetry.to_dict(), "partner": self.partner, "group": self.group}

    @classmethod
    def from_dict(cls, d: dict) -> "Node":
        return cls(id=d["id"], level=d["level"], parts=list(d["parts"]), parent=d["parent"],
                   children=list(d["children"]),
                   frame=PCAFrame.from_dict(d["frame"]) if d.get("frame") else None,
                   area=d["area"], symmetry=Symmetry.from_dict(d["symmetry"]),
                   partner=d["partner"], group=d["group"])


@dataclass
class Hierarchy:
    nodes: list[Node]
    levels: list[list[int]]

    def level(self, k: int) -> list[Node]:
        return [self.nodes[i] for i in self.levels[k]]

    @property
    def depth(self) -> int:
        return len(self.levels)

    def part_labels(self, k: int, n_parts: int) -> np.ndarray:
        """(n_parts,) index of the level-``k`` node (position in ``levels[k]``) of each part."""
        labels = np.full(n_parts, -1, dtype=np.int64)
        for pos, nid in enumerate(self.levels[k]):
            labels[self.nodes[nid].parts] = pos
        return labels

    def to_dict(self) -> dict:
        return {"nodes": [n.to_dict() for n in self.nodes], "levels": self.levels}

    @classmethod
    def from_dict(cls, d: dict) -> "Hierarchy":
        return cls([Node.from_dict(n) for n in d["nodes"]], [list(l) for l in d["levels"]])


@dataclass
class HierarchySettings:
    # a part lies "on" a splitting plane when the plane passes within this fraction of its
    # own spread (std. dev. along the plane normal) of its centre, or within plane_tol of
    # the node's diagonal (tiny parts)
    on_plane_spread: float = 0.25
    plane_tol: float = 0.005
    similar_size: float = 0.95     # keep groups within this fraction of the smallest kept area
    max_levels: int = 32
    symmetry: SymmetrySettings = field(default_factory=SymmetrySettings)


def build_hierarchy(centers: np.ndarray, singular_values: np.ndarray, areas: np.ndarray,
                    samples_of, edges: np.ndarray, settings: HierarchySettings | None = None,
                    axes: np.ndarray | None = None) -> Hierarchy:
    """Build the hierarchy of one shape.

    Parameters
    ----------
    centers : (P, 3) part centres, metres
    singular_values : (P, 3) part PCA singular values, metres
    areas : (P,) part surface areas, m^2
    samples_of : callable(list[int]) -> (N, 3) samples of those parts (for node PCA frames)
    edges : (E, 2) part adjacency (contacts, plus links joining floating groups)
    axes : (P, 3, 3) part PCA axes (rows), to measure a part's spread along a plane normal;
        default: isotropic spreads
    """
    s = settings or HierarchySettings()
    if axes is None:
        axes = np.broadcast_to(np.eye(3), (len(centers), 3, 3))
    n_parts = len(centers)
    adj = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_parts, n_parts)).tocsr()
    adj = ((adj + adj.T) > 0).tocsr()
    nodes: list[Node] = []

    def make_node(level: int, parts, parent: int) -> Node:
        parts = sorted(int(p) for p in parts)
        frame = pca_frame(samples_of(parts))
        node = Node(len(nodes), level, parts, parent, frame=frame, area=float(areas[parts].sum()))
        if len(parts) > 1:
            node.symmetry = detect_symmetry(centers[parts], singular_values[parts],
                                            scale=_diag(centers[parts], singular_values[parts]),
                                            settings=s.symmetry)
        nodes.append(node)
        return node

    root = make_node(0, range(n_parts), -1)
    levels = [[root.id]]
    while len(levels) < s.max_levels:
        previous = [nodes[i] for i in levels[-1]]
        groups: list[tuple[int, list[int]]] = []  # (parent id, parts)
        any_split = False
        for parent in previous:
            children = _split(parent, centers, singular_values, axes, s)
            any_split |= len(children) > 1
            groups.extend((parent.id, c) for c in children)
        if not any_split:
            break
        groups = _enforce_connectivity(groups, adj, areas, s.similar_size,
                                       lambda parts: singular_values[parts[0]] if len(parts) == 1
                                       else pca_frame(samples_of(parts)).singular_values,
                                       s.symmetry.shape_tol)
        if sorted(tuple(p) for _, p in groups) == sorted(tuple(n.parts) for n in previous):
            break  # every split was merged back: nothing more to gain
        level = len(levels)
        ids = []
        for parent_id, parts in groups:
            node = make_node(level, parts, parent_id)
            nodes[parent_id].children.append(node.id)
            ids.append(node.id)
        levels.append(ids)
    hierarchy = Hierarchy(nodes, levels)
    _assign_partners(hierarchy, n_parts)
    return hierarchy


def _diag(centers, sv) -> float:
    lo = (centers - 2 * sv.max(1, keepdims=True)).min(0)
    hi = (centers + 2 * sv.max(1, keepdims=True)).max(0)
    return float(np.linalg.norm(hi - lo))


def _split(node: Node, centers, sv, axes, s: HierarchySettings) -> list[list[int]]:
    """Children part lists of ``node``: by its symmetry plane, else its PCA planes."""
    parts = np.asarray(node.parts)
    if len(parts) < 2:
        return [list(parts)]
    c = centers[parts]
    floor = s.plane_tol * _diag(c, sv[parts])
    planes = []
    plane = node.symmetry.split_plane(c) if node.symmetry.kind != "none" else None
    if plane is not None:
        planes.append(plane)
    for k in range(3):
        planes.append((node.frame.axes[k], node.frame.center))
    for normal, point in planes:
        dist = (c - point) @ normal
        # each part's spread along the normal: sqrt(sum_k (axis_k . n)^2 s_k^2)
        spread = np.sqrt(np.einsum("pk,pk->p", (axes[parts] @ normal) ** 2, sv[parts] ** 2))
        on = np.abs(dist) <= np.maximum(floor, s.on_plane_spread * spread)
        neg, pos = (dist < 0) & ~on, (dist > 0) & ~on
        children = [parts[m].tolist() for m in (neg, pos, on) if m.any()]
        if len(children) >= 2:
            return children
    return [list(parts)]


def _enforce_connectivity(groups, adj, areas, similar_size: float, spread_of=None, shape_tol: float = 0.15):
    """Separate every group into contact-connected pieces, then merge back to the count.

    The largest pieces are kept, as many as there were groups (counted per parent).
    Pieces tied with the smallest kept one are kept too (thesis: within 95 % of its area), so that equal limbs
    stay apart however the sort broke the tie; we call pieces tied only when their PCA
    spreads (``spread_of(parts)``) also agree within ``shape_tol``, so that a leg and a
    slat of the same area by coincidence do not both escape merging.
    """
    target = len(groups)
    # pieces = components of the adjacency restricted to edges inside one group (one call)
    n_parts = adj.shape[0]
    group_of = np.full(n_parts, -1, dtype=np.int64)
    for g, (_, parts) in enumerate(groups):
        group_of[parts] = g
    coo = adj.tocoo()
    inside = (group_of[coo.row] == group_of[coo.col]) & (group_of[coo.row] >= 0)
    sub = coo_matrix((np.ones(int(inside.sum())), (coo.row[inside], coo.col[inside])), shape=adj.shape)
    _, label = connected_components(sub, directed=False)
    pieces: list[tuple[int, list[int]]] = []
    for parent, parts in groups:
        parts = np.asarray(parts)
        for c in np.unique(label[parts]):
            pieces.append((parent, parts[label[parts] == c].tolist()))
    if len(pieces) == target:
        return pieces
    area = np.array([areas[p].sum() for _, p in pieces])
    order = np.argsort(-area, kind="stable")
    # each parent keeps as many pieces as it had groups (so the level keeps its node
    # count), chosen by area within the parent: a small node can split even when another
    # parent's pieces are larger, and merges stay inside the parent (levels nest)
    groups_of_parent: dict[int, int] = {}
    for parent, _ in groups:
        groups_of_parent[parent] = groups_of_parent.get(parent, 0) + 1
    by_parent: dict[int, list[int]] = {}
    for i in order.tolist():
        by_parent.setdefault(pieces[i][0], []).append(i)
    kept: set[int] = set()
    for parent, ranked in by_parent.items():
        n_keep = groups_of_parent[parent]
        kept |= set(ranked[:n_keep])
        smallest = ranked[n_keep - 1]
        band = [i for i in ranked[n_keep:] if area[i] >= similar_size * area[smallest]]
        if band and spread_of is not None:
            ref = [k for k in ranked[:n_keep] if area[k] <= area[smallest] / similar_size]
            ref_spread = [spread_of(pieces[k][1]) for k in ref]

            def tied(i, refs=ref_spread):
                sp = spread_of(pieces[i][1])
                return any(np.all(np.abs(sp - r) <= shape_tol * np.maximum(sp, r) + 1e-12) for r in refs)

            band = [i for i in band if tied(i)]
        kept |= set(band)
    part_piece = np.empty(adj.shape[0], dtype=np.int64)
    for i, (_, p) in enumerate(pieces):
        part_piece[p] = i
    members = {i: list(pieces[i][1]) for i in range(len(pieces))}
    pending = [i for i in order.tolist() if i not in kept]
    # merge the largest pending pieces first into the smallest touching kept piece of the
    # same parent; a piece touching only other pending pieces waits for them
    while pending:
        progressed = False
        for i in list(pending):
            touching = {int(part_piece[j]) for j in adj[members[i]].indices} - {i}
            candidates = [k for k in touching if k in kept and pieces[k][0] == pieces[i][0]]
            if not candidates:
                continue
            dest = min(candidates, key=lambda k: (float(areas[members[k]].sum()), k))
            members[dest].extend(members[i])
            part_piece[members[i]] = dest
            pending.remove(i)
            progressed = True
        if not progressed:
            kept |= set(pending)  # pieces with no adjacency inside their parent stay apart
            break
    return [(pieces[i][0], sorted(members[i])) for i in sorted(kept, key=lambda k: (pieces[k][0], min(members[k])))]


def _assign_partners(h: Hierarchy, n_parts: int) -> None:
    """Partner and symmetry group of every node, level by level.

    Node X's partner is the node Y on the same level whose part set the outermost ancestor's
    symmetry (the most global one, usually the shape's dominant mirror) maps X's part set
    onto. X's group joins every node that any ancestor's
    symmetry maps it onto (a chair's four legs: left-right by the root's mirror, front-back
    by a side's own symmetry), so blending can switch a whole group together.
    """
    next_group = 0
    for ids in h.levels:
        level_nodes = [h.nodes[i] for i in ids]
        key_of = {tuple(n.parts): n.id for n in level_nodes}
        parent_of = {n.id: n.parent for n in h.nodes}
        link: dict[int, set[int]] = {n.id: set() for n in level_nodes}
        for node in level_nodes:
            ancestors = []
            anc = node.parent
            while anc >= 0:
                ancestors.append(anc)
                anc = parent_of[anc]
            for anc in reversed(ancestors):  # root first: the most global symmetry names the partner
                a = h.nodes[anc]
                sym = a.symmetry
                if sym.kind != "none":
                    local = {p: k for k, p in enumerate(a.parts)}
                    for mapping in (sym.part_map, sym.part_map_inverse):
                        if len(mapping) != len(a.parts):
                            continue
                        mapped = [mapping[local[p]] for p in node.parts]
                        if min(mapped) < 0:
                            continue
                        other = key_of.get(tuple(sorted(a.parts[m] for m in mapped)))
                        if other is not None and other != node.id:
                            if node.partner < 0:
                                node.partner = other
                            link[node.id].add(other)
                            link[other].add(node.id)
        # groups: connected components of the partner links on this level
        seen: set[int] = set()
        for node in level_nodes:
            if node.id in seen:
                continue
            stack, comp = [node.id], []
            while stack:
                x = stack.pop()
                if x in seen:
                    continue
                seen.add(x)
                comp.append(x)
                stack.extend(link[x] - seen)
            for x in comp:
                h.nodes[x].group = next_group
            next_group += 1
