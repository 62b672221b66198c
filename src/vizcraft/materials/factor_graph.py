"""The factor graph of a query's unknown materials (thesis section 6.2, Eqs. 6.5-6.8).

Variables: one per query part, states = the candidate materials ``C``.

* Unary (Eq. 6.5): ``phi_n(c) = sum_k rho_mat(c, M_k) rho_part(P_n, P_k) rho_shp(S, S(P_k))``
  over the material-bearing parts ``k`` of the ``similar_objects`` database objects most
  similar to the query (the thesis's threshold on ``rho_shp``, as a fixed count so query
  time does not grow with the database).
  Added to those parts (``part_neighbours``, default 16): each query part's own nearest
  database parts wherever they are, weighted the same way (their object's ``rho_shp``, at
  least ``object_weight_floor``). On the development split of the shared models only half
  of the query parts' nearest database parts lie in the 30 most similar objects, and 1-NN
  restricted to those objects falls from 38.1 % to 31.7 % top-1; with the neighbours the
  full model's top-1 rose from 32.8 % to 35.4 % and its plausibility from 0.142 to 0.167.
  ``sigma_s`` is the distance of the 5th nearest object (``object_neighbours``; the 15th
  gave error 1.116 and top-5 52.6 % there, the 5th 1.058 and 53.6 %).
  Two retrieval terms join the same sum, as more weighted database parts (so a new candidate
  extends them exactly): **nearest parts** (``retrieval_weight`` 3, ``retrieval_neighbours``
  8) with weights ``rho_part(P_n, P_k)`` times :func:`adaptive_weights` of width
  ``retrieval_width`` (0.5) relative to the part's own nearest distance, and the **most
  similar object's parts** (``object_copy_weight`` 0.3) with weights ``rho_shp`` of that
  object times the same sharp kernel over its parts times ``rho_part``. Both are scaled by
  the absolute ``rho_part``, so a part unlike everything stays flat. Why: on the development split the
  kernel sum alone is smooth (the unary's first choice has median probability 0.27 over an
  effective 12 candidates), and where 1-NN was right and the full model wrong the unary had
  ranked the truth first on 2 of 82 parts (median rank 6): the context factors had not moved
  it, the unary had hedged (``benchmarks/materials_diagnose.py``). With both terms the dev
  split's full top-1 rose from 33.8 % to 38.8 %, top-5 from 54.2 % to 59.1 % (1-NN 38.1 %,
  the most similar object's copy 57.3 %).
* Contact (Eq. 6.6), on every query pair in contact:
  ``psi_d(c_i, c_j) = sum_(u,v) rho_mat(c_i, M_u) rho_mat(c_j, M_v) rho_part(i, u)
  rho_part(j, v) rho_dis(d_ij, d_uv) rho_shp(S, S(P_u))`` over the database contact pairs of
  those objects, both orientations; only the ``max_contact_terms`` largest weights per query
  pair are summed (the rest are negligible: they multiply two peaked part similarities).
  With ``contact_mode="compatibility"`` (the default) each contact sum is divided by the
  product of its own row and column sums (times its total): the factor keeps how the two
  materials co-occur, not each part's evidence a second time (the unary has it, from more
  parts); on the development split class top-1 42.4 % -> 43.9 %, top-1 35.4 % -> 34.5 %
  (both within noise), plausibility 0.178 -> 0.181. ``"thesis"`` is Eq. 6.6 as written.
* Similar shape (Eq. 6.7), on every query pair with ``rho_part >= shape_edge_threshold``:
  ``psi_s(c_i, c_j) = rho_mat(c_i, c_j)``, raised to beta and then balanced to unit row sums
  (:func:`balanced`; a deviation: see there).
* Joint (Eq. 6.8): ``prod phi * prod psi_d^alpha * prod psi_s^beta``; a pair that is both
  in contact and similar gets one factor ``psi_d^alpha psi_s^beta``.

Honest flat results: every unary sum gets a pseudo-count :data:`PRIOR_MASS` (1 % of the mass
one identical database part contributes) spread evenly over the candidates, so a part unlike
anything in the database gets a flat distribution instead of one decided by the least-unlike
part. Each contact sum gets a pseudo-count ``contact_prior`` (default 1.0: the mass of one
identical database pair) spread over the C x C cells. Without it a contact factor summed from
one or two database pairs is a near-delta (peak / floor ratios of 10^5) that overrides the
unary evidence; 1.0 was chosen on a documented development split of the shared corpus
(objects with ``crc32(name) % 3 == 0``), never on the held-out objects. The ``1 / |E_d|`` of Eq. 6.6 is dropped: potentials are
defined up to scale.

:class:`QueryFactors` keeps the raw sums and the weights behind them, so a new candidate
material (a user's slider material) extends every factor by one state exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .memex import Database, ObjectRecord
from .similarity import (
    PART_SIGMA_FLOOR,
    gaussian,
    l1_distances,
    object_bandwidth,
    part_bandwidth_direct,
    spatial_similarity,
)

PRIOR_MASS = 0.01
MAX_REFERENCE_PARTS = 2048
"""The query parts' bandwidths sigma_p are the 1 % quantile of their distances to the
database parts; above this many parts, to a fixed random sample of them."""


@dataclass
class QueryGraph:
    """The query memex graph: contact and similar-shape edges between query parts.

    edges : (F, 2) i < j;  is_contact, is_similar : (F,) bool;
    centre_distance : (F,) centre-of-mass distance / diagonal;  part_similarity : (F,) rho_part
    """

    edges: np.ndarray
    is_contact: np.ndarray
    is_similar: np.ndarray
    centre_distance: np.ndarray
    part_similarity: np.ndarray


@dataclass
class QueryFactors:
    """Raw potentials of one query against one database, plus what they were summed from.

    Attributes
    ----------
    unary_raw : (N, C) Eq. 6.5 sums
    contact_raw : (F, C, C) Eq. 6.6 sums (zero for edges that are not contacts)
    graph : QueryGraph
    candidate_vectors : (C, 8)
    candidate_materials : list of Material (C)
    sigma_material : float
    unary_weights : (N, Ks) rho_part * rho_shp of the selected database parts
    unary_vectors : (Ks, 8) their materials
    contact_weights : (F, T) the kept Eq. 6.6 weights per edge (0 for non-contact edges)
    contact_u, contact_v : (F, T, 8) materials of the kept database pair's two parts
    similar_objects : (S,) database object indices used, most similar first
    object_similarity : (S,) rho_shp of those
    palette : (C,) per candidate, 1 / rank (1 the most similar) of the most similar of the
        ``palette_objects`` most similar objects that uses it, else 0 (:func:`rank_alternatives`)
    palette_weight : how much earlier, in log-marginal units, the palette's candidates come
    """

    unary_raw: np.ndarray
    contact_raw: np.ndarray
    graph: QueryGraph
    candidate_vectors: np.ndarray
    candidate_materials: list
    sigma_material: float
    unary_weights: np.ndarray
    unary_vectors: np.ndarray
    contact_weights: np.ndarray
    contact_u: np.ndarray
    contact_v: np.ndarray
    similar_objects: np.ndarray
    object_similarity: np.ndarray
    alpha: float = 1.0
    beta: float = 20.0
    contact_mode: str = "thesis"
    contact_prior: float = 1.0
    contact_marginal_power: float = 1.0
    contact_evidence_mass: float = 0.0
    palette: np.ndarray | None = None
    palette_weight: float = 0.0

    @property
    def n_vars(self) -> int:
        return len(self.unary_raw)

    @property
    def n_candidates(self) -> int:
        return self.unary_raw.shape[1]

    def unary_potential(self) -> np.ndarray:
        """(N, C) normalised, positive, finite unary potentials."""
        C = self.n_candidates
        unary = self.unary_raw + PRIOR_MASS / C
        unary = unary / unary.sum(1, keepdims=True)
        return np.nan_to_num(unary, nan=1.0 / C)

    def similar_potential(self) -> np.ndarray:
        """(C, C) the potential every similar-shape factor has: balanced ``rho_mat^beta``."""
        rho = gaussian(l1_distances(self.candidate_vectors, self.candidate_vectors), self.sigma_material)
        # floor: exp(-beta d²/sigma²) underflows to 0 for far candidates; keep it positive
        return balanced(np.maximum(rho, 1e-150) ** self.beta)

    def pairwise_potentials(self, which: np.ndarray | None = None) -> np.ndarray:
        """(F', C, C) positive pairwise potentials of the factors ``which`` selects ((F,) bool,
        default all), rows indexed by the state of ``graph.edges[f, 0]``.

        A query's similar-shape factors all have :meth:`similar_potential`; a session gives
        only the others to BP (each (C, C) of a few hundred factors is large), and that one
        matrix once."""
        C = self.n_candidates
        g = self.graph
        which = np.ones(len(g.edges), bool) if which is None else np.asarray(which, bool)
        pair = np.ones((int(which.sum()), C, C))
        contact, similar = g.is_contact[which], g.is_similar[which]
        if contact.any():
            raw = self.contact_raw[np.flatnonzero(which)[contact]]
            c = raw + self.contact_prior / (C * C)
            # (a power of 1 is skipped: x ** 1.0 is x exactly, and the power is slow)
            if self.contact_mode == "compatibility":
                # divide out the pair's own marginals: the factor keeps only how the two
                # materials co-occur, not each part's evidence again (the unary has it)
                own = c.sum(axis=(1, 2), keepdims=True) / (c.sum(2, keepdims=True) * c.sum(1, keepdims=True))
                c = c * (own if self.contact_marginal_power == 1.0 else own ** self.contact_marginal_power)
            c = c / c.max(axis=(1, 2), keepdims=True)
            exponent = np.full((len(c), 1, 1), self.alpha)
            if self.contact_evidence_mass > 0:
                # a factor summed from little evidence (parts of dissimilar objects) is
                # tempered toward flat: exponent alpha * m / (m + M), m its raw mass
                mass = raw.sum(axis=(1, 2))
                exponent *= (mass / (mass + self.contact_evidence_mass))[:, None, None]
            pair[contact] *= c if (exponent == 1.0).all() else c ** exponent
        if similar.any():
            pair[similar] *= self.similar_potential()
        return np.maximum(pair, 1e-300)

    def potentials(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(unary (N, C), edges (F, 2), pairwise (F, C, C)): normalised, positive, finite."""
        return self.unary_potential(), self.graph.edges, self.pairwise_potentials()

    def add_candidate(self, vector: np.ndarray, material) -> int:
        """Add one candidate material (its (8,) descriptor): every factor grows by one state.

        Returns the new candidate's index.
        """
        v = np.asarray(vector, float).reshape(1, -1)
        rho_new = gaussian(l1_distances(v, self.unary_vectors), self.sigma_material)[0]      # (Ks,)
        col = self.unary_weights @ rho_new
        self.unary_raw = np.concatenate([self.unary_raw, col[:, None]], axis=1)
        F, T = self.contact_weights.shape
        C = self.n_candidates - 1
        new_raw = np.zeros((F, C + 1, C + 1))
        new_raw[:, :C, :C] = self.contact_raw
        if F and T:
            cand = np.concatenate([self.candidate_vectors, v])
            ru = gaussian(l1_distances(cand, self.contact_u), self.sigma_material)   # (F, C+1, T)
            rv = gaussian(l1_distances(cand, self.contact_v), self.sigma_material)
            w = self.contact_weights[:, None, :]
            new_raw[:, C, :] = np.matmul(ru[:, C:C + 1, :] * w, rv.transpose(0, 2, 1))[:, 0, :]
            new_raw[:, :, C] = np.matmul(ru * w, rv[:, C:C + 1, :].transpose(0, 2, 1))[:, :, 0]
        self.contact_raw = new_raw
        self.candidate_vectors = np.concatenate([self.candidate_vectors, v])
        self.candidate_materials = list(self.candidate_materials) + [material]
        if self.palette is not None:
            self.palette = np.r_[self.palette, 0.0]          # no database object uses a new material
        return self.n_candidates - 1


def balanced(matrix: np.ndarray, iterations: int = 50) -> np.ndarray:
    """Symmetric Sinkhorn scaling ``diag(s) M diag(s)`` of a symmetric positive (C, C) matrix to unit row sums.

    Used on the similar-shape potential: ``rho_mat^beta`` has larger row sums for candidates
    that happen to have near-duplicate candidates, and BP on a clique of similar parts would
    amplify that into a confident choice without any evidence. Balanced, a flat unary stays
    flat, and the potential still only prefers equal (similar) materials.
    """
    m = np.asarray(matrix, float)
    s = np.ones(len(m))
    for _ in range(iterations):
        s = np.sqrt(s / np.maximum(m @ s, 1e-300))
    out = s[:, None] * m * s[None, :]
    return out / out.max()


def _batched_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for stacks (B, n, k) @ (B, k, m), via single-threaded torch (faster than numpy's loop)."""
    import torch  # here, not at the top: 1.7-2.1 s of imports (see bp.py)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # float32: these are sums of products of similarities in [0, 1]; 7 digits are plenty
        return torch.bmm(torch.from_numpy(np.ascontiguousarray(a, np.float32)),
                         torch.from_numpy(np.ascontiguousarray(b, np.float32))).numpy().astype(np.float64)
    finally:
        torch.set_num_threads(threads)


def _nearest_parts(q_desc: np.ndarray, db: Database, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each query part's ``k`` nearest database parts in shape (L1), nearest first.

    Returns ``(parts (N, k'), distances (N, k'))``: global part indices and their L1
    descriptor distances, ``k' = min(k, database parts)``. The neighbours are shortlisted by
    L2 distance, one matrix product (the L1 distances to every database part cost 0.7 s for
    a 239-part query against 4,800 parts on this machine; the product 30 ms), then ranked by
    the exact L1 distance among the ``2 k`` nearest in L2.
    """
    import torch  # here, not at the top: 1.7-2.1 s of imports (see bp.py)

    m = db.memex
    P = m.part_descriptors[db.parts]
    q = q_desc.astype(np.float32)
    d2 = (P * P).sum(1)[None, :] - 2.0 * (q @ P.T)
    L = min(2 * k, len(db.parts))
    # torch.topk: 11 ms where np.argpartition takes 29 ms on (239, 4828) on this machine
    short = torch.topk(torch.from_numpy(d2), L, dim=1, largest=False).indices.numpy()
    exact = np.abs(P[short] - q[:, None, :]).sum(-1, dtype=np.float64)                      # (N, L)
    order = np.argsort(exact, axis=1, kind="stable")[:, :min(k, L)]
    return db.parts[np.take_along_axis(short, order, 1)], np.take_along_axis(exact, order, 1)


def _neighbour_weights(near: np.ndarray, near_dist: np.ndarray, db: Database, sel_parts: np.ndarray,
                       sigma_q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The unary's extra parts: each query part's ``k`` nearest database parts not among ``sel_parts``.

    ``near``, ``near_dist`` : (N, >= k) from :func:`_nearest_parts`. Returns ``(parts (E,),
    weights (N, E))``: the union of those parts and each query part's ``rho_part`` to them
    (zero where a part is not among that query part's own ``k`` nearest).
    """
    glob, dist = near[:, :k], near_dist[:, :k]
    new = ~np.isin(glob, sel_parts)
    extra = np.unique(glob[new])
    w = np.zeros((len(glob), len(extra)))
    if len(extra):
        rows = np.nonzero(new)
        cols = np.searchsorted(extra, glob[new])
        w[rows[0], cols] = gaussian(dist[new], np.minimum(sigma_q[rows[0]], db.sigma_part[glob[new]]))
    return extra, w


def adaptive_weights(distances: np.ndarray, width: float, floor: float = PART_SIGMA_FLOOR) -> np.ndarray:
    """Sharp, scale-free kernel weights over each row's candidates, summing to 1 per row.

    ``distances`` : (N, R) L1 distances (inf where a column does not apply). Row n's weights
    are ``exp(-(d^2 - d_min^2) / (width * max(d_min, floor))^2)``, normalised: with the
    nearest at distance ``d_min``, one at ``1.5 d_min`` keeps ``exp(-1.25 / width^2)`` of its
    weight. The bandwidth follows the row's own nearest distance, so a part with a close
    match copies it and one with only distant matches averages over its few nearest.
    """
    d = np.asarray(distances, float)
    finite = np.isfinite(d)
    dmin = np.where(finite, d, np.inf).min(1, keepdims=True)
    dmin = np.where(np.isfinite(dmin), dmin, 0.0)
    h = width * np.maximum(dmin, floor)
    w = np.where(finite, np.exp(-(np.where(finite, d, 0.0) ** 2 - dmin ** 2) / (h * h)), 0.0)
    total = w.sum(1, keepdims=True)
    return np.divide(w, total, out=np.zeros_like(w), where=total > 0)


def query_graph(record: ObjectRecord, part_dist: np.ndarray, sigma_q: np.ndarray, contact_fraction: float,
                shape_edge_threshold: float, max_similar: int = 6) -> QueryGraph:
    """Contact edges (gap <= ``contact_fraction``) and similar-shape edges of a query.

    Parameters
    ----------
    record : the query's ObjectRecord
    part_dist : (N, N) L1 distances between the query's part descriptors
    sigma_q : (N,) the query parts' bandwidths
    """
    n = len(record.part_names)
    pairs = record.contact_pairs[record.contact_gap <= contact_fraction] if len(record.contact_pairs) \
        else np.zeros((0, 2), np.int64)
    # similar-shape edges: pairs with rho_part >= threshold, each part keeping only its
    # ``max_similar`` most similar partners (a kNN graph, symmetrised): a shelf of 300 equal
    # books would otherwise be a clique of 45,000 factors; a kNN graph of a clique is still
    # connected, so a fixation still reaches every copy
    sim_set = set()
    if n > 1:
        rho = gaussian(part_dist, np.minimum(sigma_q[:, None], sigma_q[None, :]))
        np.fill_diagonal(rho, 0.0)
        k = min(max_similar, n - 1)
        nearest = np.argsort(-rho, axis=1, kind="stable")[:, :k]
        rows = np.repeat(np.arange(n), k)
        cols = nearest.reshape(-1)
        ok = rho[rows, cols] >= shape_edge_threshold
        a, b = np.minimum(rows[ok], cols[ok]), np.maximum(rows[ok], cols[ok])
        sim_set = set(zip(a.tolist(), b.tolist()))
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    contact_set = set(zip(np.minimum(pairs[:, 0], pairs[:, 1]).tolist(), np.maximum(pairs[:, 0], pairs[:, 1]).tolist()))
    all_edges = sorted(contact_set | sim_set)
    edges = np.array(all_edges, np.int64).reshape(-1, 2)
    is_contact = np.array([e in contact_set for e in all_edges], bool)
    is_similar = np.array([e in sim_set for e in all_edges], bool)
    c = record.part_centres
    cd = np.linalg.norm(c[edges[:, 0]] - c[edges[:, 1]], axis=1) if len(edges) else np.zeros(0)
    ps = gaussian(part_dist[edges[:, 0], edges[:, 1]], np.minimum(sigma_q[edges[:, 0]], sigma_q[edges[:, 1]])) \
        if len(edges) else np.zeros(0)
    return QueryGraph(edges, is_contact, is_similar, cd, ps)


def object_palette(memex, objects: np.ndarray, parts: np.ndarray, candidate_vectors: np.ndarray) -> np.ndarray:
    """(C,) per candidate: ``1 / (r + 1)`` for the first of ``objects`` (database object
    indices, most similar first; r its rank) whose parts among ``parts`` (database part
    indices) have a material nearest that candidate (L1 on the 8-vectors), else 0."""
    palette = np.zeros(len(candidate_vectors))
    for rank, o in enumerate(np.asarray(objects)):
        own = parts[memex.part_object[parts] == o]
        if len(own):
            used = np.unique(np.argmin(l1_distances(memex.part_vectors[own], candidate_vectors), axis=1))
            palette[used] = np.maximum(palette[used], 1.0 / (rank + 1))
    return palette


def class_first_choice(marginals: np.ndarray, classes) -> np.ndarray:
    """(N,) each part's choice: the most probable candidate of the most probable material class.

    A class's probability is the sum of its candidates' marginals; a candidate without a
    class (a name that says only a colour or a number) is a class of its own. The marginal's
    maximum alone can pick a lone candidate of one kind over a kind that holds more of the
    probability split among several shades (one wood at 0.3 against three metals at 0.25,
    0.25, 0.2): that is the material of the wrong kind users see. Where every candidate has a
    class, choosing the kind first is the decision with the fewest expected class errors, at
    a small cost in exact top-1 (``benchmarks/materials_decision.py`` scores both decisions;
    the figures are in ``benchmarks/RESULTS.md``).

    marginals : (N, C);  classes : (C,) class name or None per candidate

    >>> class_first_choice(np.array([[0.3, 0.25, 0.25, 0.2]]), ["wood", "metal", "metal", "metal"]).tolist()
    [1]
    >>> class_first_choice(np.array([[0.3, 0.25, 0.25, 0.2]]), ["wood", None, None, None]).tolist()
    [0]
    """
    marginals = np.asarray(marginals, np.float64)
    group = _class_groups(classes)                             # (C,)
    best = _class_mass(marginals, group).argmax(1)             # (N,) the most probable class
    within = np.where(group[None, :] == best[:, None], marginals, -np.inf)
    return within.argmax(1)


def _class_groups(classes) -> np.ndarray:
    """(C,) int: a group number per candidate, one per class and one per classless candidate."""
    labels = [c if c is not None else ("", i) for i, c in enumerate(classes)]
    index = {label: k for k, label in enumerate(dict.fromkeys(labels))}
    return np.array([index[label] for label in labels], np.int64)


def class_probabilities(marginals: np.ndarray, classes) -> np.ndarray:
    """(N, C) per part and candidate, the probability of the candidate's material class: the
    sum of the marginals of the candidates of that class (its own marginal for a candidate
    without a class).

    >>> class_probabilities(np.array([[0.3, 0.25, 0.25, 0.2]]), ["wood", "metal", "metal", None]).tolist()
    [[0.3, 0.5, 0.5, 0.2]]
    """
    marginals = np.asarray(marginals, np.float64)
    group = _class_groups(classes)
    return _class_mass(marginals, group)[:, group]


def _class_mass(marginals: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(N, G) per part, the summed marginals (N, C) of each candidate group (``group`` (C,),
    :func:`_class_groups`)."""
    if len(group) != marginals.shape[1]:
        raise ValueError(f"{len(group)} candidate classes for {marginals.shape[1]} candidates")
    mass = np.zeros((len(marginals), group.max() + 1 if len(group) else 0))
    np.add.at(mass, (slice(None), group), marginals)
    return mass


def rank_alternatives(marginals: np.ndarray, palette: np.ndarray | None, weight: float,
                      chosen: np.ndarray | None = None) -> np.ndarray:
    """(N, C) candidates per part, best first: the chosen one (default the marginal's
    maximum), then the others by ``log marginal + weight * palette``.

    The marginals of a converged graph are sharp: past the first few candidates they say
    little about which alternative a user would pick next, and the materials the most
    similar objects use are better alternatives (more true materials among the first five on
    the dev split: ``benchmarks/materials_alternatives.py``). The first choice stays the model's.
    """
    marginals = np.asarray(marginals, np.float64)
    if palette is not None and len(palette) != marginals.shape[1]:
        raise ValueError(f"the palette has {len(palette)} candidates, the marginals {marginals.shape[1]}")
    first = marginals.argmax(1) if chosen is None else np.asarray(chosen)
    score = np.log(np.maximum(marginals, 1e-300))
    if palette is not None and weight:
        score = score + weight * np.asarray(palette)[None, :]
    score[np.arange(len(score)), first] = np.inf
    return np.argsort(-score, axis=1, kind="stable")


def compute_factors(record: ObjectRecord, db: Database) -> QueryFactors:
    """All potentials of a query (its :class:`ObjectRecord`) against a :class:`Database` view."""
    m = db.memex
    s = db.settings
    q_desc = np.asarray(record.part_descriptors, np.float64)
    # object similarity (Eq. 6.3) and the most similar objects
    d_obj = np.abs(m.object_descriptors[db.objects].astype(np.float64) - record.object_descriptor[None]).sum(1)
    sigma_s = object_bandwidth(d_obj, s.object_neighbours)
    order = np.argsort(d_obj, kind="stable")[: s.similar_objects]
    sel_obj = db.objects[order]
    rho_obj = gaussian(d_obj[order], sigma_s)
    obj_weight = np.zeros(m.n_objects)
    obj_weight[sel_obj] = rho_obj
    # parts of those objects, and the query parts' bandwidths from all database parts
    sel_parts = db.parts[np.isin(m.part_object[db.parts], sel_obj)]
    if len(db.parts) > MAX_REFERENCE_PARTS:
        rng = np.random.default_rng(s.seed)
        ref = np.sort(rng.choice(db.parts, MAX_REFERENCE_PARTS, replace=False))
    else:
        ref = db.parts
    # the distances to the reference parts and to the similar objects' parts, each pair once
    # (a random reference sample holds some of those parts too)
    cols = np.union1d(ref, sel_parts)
    d_cols = l1_distances(q_desc, m.part_descriptors[cols], np.float32)
    d_ref = d_cols if len(cols) == len(ref) else d_cols[:, np.searchsorted(cols, ref)]
    sigma_q = part_bandwidth_direct(d_ref, s.part_fraction)
    d_sel = d_cols[:, np.searchsorted(cols, sel_parts)]
    rho_part = gaussian(d_sel, np.minimum(sigma_q[:, None], db.sigma_part[sel_parts][None, :]))   # (N, Ks)
    # the unary's object weights: rho_shp of every database object, at least object_weight_floor
    unary_obj = np.zeros(m.n_objects)
    unary_obj[db.objects] = np.maximum(gaussian(d_obj, sigma_s), s.object_weight_floor)
    unary_parts, unary_rho = sel_parts, rho_part
    k_near = max(s.part_neighbours, s.retrieval_neighbours if s.retrieval_weight > 0 else 0)
    if k_near > 0:
        near, near_dist = _nearest_parts(q_desc, db, k_near)
    if s.part_neighbours > 0:
        # each query part's own nearest database parts, wherever they are: on the shared models
        # only half of the parts' nearest database parts lie in the 30 most similar objects
        extra, extra_rho = _neighbour_weights(near, near_dist, db, sel_parts, sigma_q, s.part_neighbours)
        if len(extra):
            unary_parts = np.concatenate([sel_parts, extra])
            unary_rho = np.concatenate([rho_part, extra_rho], axis=1)
    unary_w = unary_rho * unary_obj[m.part_object[unary_parts]][None, :]                   # (N, Ku)
    blocks_w, blocks_p = [unary_w], [unary_parts]
    if s.retrieval_weight > 0 and k_near > 0:
        # retrieval evidence: the query part's few nearest database parts wherever they are,
        # under a sharp kernel scaled to its own nearest distance (1-NN when one match is
        # clearly closest), times their absolute similarity (a part unlike everything stays flat)
        r = min(s.retrieval_neighbours, near.shape[1])
        g, dist = near[:, :r], near_dist[:, :r]
        absolute = gaussian(dist, np.minimum(sigma_q[:, None], db.sigma_part[g]))
        w = s.retrieval_weight * adaptive_weights(dist, s.retrieval_width) * absolute
        parts_r, inv = np.unique(g, return_inverse=True)
        wr = np.zeros((len(q_desc), len(parts_r)))
        np.add.at(wr, (np.repeat(np.arange(len(q_desc)), r), inv.reshape(-1)), w.reshape(-1))
        blocks_w.append(wr)
        blocks_p.append(parts_r)
    if s.object_copy_weight > 0 and len(order):
        # the most similar whole object's parts: each query part's nearest ones under the same
        # sharp kernel, so that object's materials come early in every part's ranking; times
        # their absolute similarity, as above
        best = sel_obj[0]
        cols = np.flatnonzero(m.part_object[sel_parts] == best)
        if len(cols):
            dist = d_sel[:, cols].astype(np.float64)
            w = s.object_copy_weight * rho_obj[0] * adaptive_weights(dist, s.retrieval_width) * rho_part[:, cols]
            blocks_w.append(w)
            blocks_p.append(sel_parts[cols])
    if len(blocks_w) > 1:
        unary_w = np.concatenate(blocks_w, axis=1)
        unary_parts = np.concatenate(blocks_p)
    vec_sel = m.part_vectors[sel_parts]
    unary_vec = m.part_vectors[unary_parts]
    cand = db.candidate_vectors
    rho_mat_u = gaussian(l1_distances(cand, unary_vec), db.sigma_material)                  # (C, Ku)
    rho_mat_sel = rho_mat_u[:, :len(sel_parts)]
    unary_raw = unary_w @ rho_mat_u.T
    # query graph
    qd = l1_distances(q_desc, q_desc, np.float32).astype(np.float64)
    graph = query_graph(record, qd, sigma_q, s.contact_fraction, s.shape_edge_threshold, s.max_similar_edges)
    F, C = len(graph.edges), len(cand)
    T = s.max_contact_terms
    contact_raw = np.zeros((F, C, C))
    cw = np.zeros((F, 0))
    cu = np.zeros((F, 0, 8))
    cv = np.zeros((F, 0, 8))
    dbc = db.contacts[np.isin(m.part_object[m.contact_pairs[db.contacts, 0]], sel_obj)] if len(db.contacts) \
        else np.zeros(0, np.int64)
    ce = np.flatnonzero(graph.is_contact)
    if len(ce) and len(dbc):
        u = np.concatenate([m.contact_pairs[dbc, 0], m.contact_pairs[dbc, 1]])   # both orientations
        v = np.concatenate([m.contact_pairs[dbc, 1], m.contact_pairs[dbc, 0]])
        duv = np.concatenate([m.contact_centre_distance[dbc]] * 2)
        cu_idx = np.searchsorted(sel_parts, u)   # sel_parts is sorted (a filtered db.parts)
        cv_idx = np.searchsorted(sel_parts, v)
        qi, qj = graph.edges[ce, 0], graph.edges[ce, 1]
        w = (rho_part[qi][:, cu_idx] * rho_part[qj][:, cv_idx]
             * spatial_similarity(graph.centre_distance[ce], duv, db.sigma_spatial)
             * obj_weight[m.part_object[u]][None, :])                                       # (Fc, 2E)
        t = min(T, w.shape[1])
        top = np.argpartition(-w, t - 1, axis=1)[:, :t] if t < w.shape[1] else np.tile(np.arange(t), (len(ce), 1))
        wt = np.take_along_axis(w, top, 1)                                                  # (Fc, t)
        ru = rho_mat_sel[:, cu_idx[top]].transpose(1, 0, 2)                                 # (Fc, C, t)
        rv = rho_mat_sel[:, cv_idx[top]].transpose(1, 0, 2)
        contact_raw[ce] = _batched_products(ru * wt[:, None, :], rv.transpose(0, 2, 1))
        cw = np.zeros((F, t))
        cw[ce] = wt
        cu = np.zeros((F, t, 8))
        cv = np.zeros((F, t, 8))
        cu[ce] = vec_sel[cu_idx[top]]
        cv[ce] = vec_sel[cv_idx[top]]
    return QueryFactors(
        palette=object_palette(m, sel_obj[: s.palette_objects], sel_parts, cand), palette_weight=s.palette_weight,
        unary_raw=np.nan_to_num(unary_raw), contact_raw=contact_raw, graph=graph,
        candidate_vectors=cand.copy(), candidate_materials=list(db.candidate_materials),
        sigma_material=db.sigma_material, unary_weights=unary_w, unary_vectors=unary_vec, contact_weights=cw,
        contact_u=cu, contact_v=cv, similar_objects=sel_obj, object_similarity=rho_obj, alpha=s.alpha, beta=s.beta,
        contact_prior=s.contact_prior, contact_mode=s.contact_mode, contact_marginal_power=s.contact_marginal_power,
        contact_evidence_mass=s.contact_evidence_mass)
