"""Interactive material session (thesis section 6.3): assign, suggest, fix, unfix, add, transfer.

:class:`MaterialSession` keeps one query's factor graph. Each user action changes only what
it must and re-runs belief propagation:

* ``fix(part, c)``: the part's variable leaves the graph; every pairwise factor joining it to a
  free part becomes a unary factor of that part (the row / column of the fixed state is
  multiplied into the neighbour's unary); factors between two fixed parts drop out.
* ``unfix(part)``: the variable and its factors come back exactly (the session never
  modifies the full factor graph, it rebuilds the reduced one from it).
* ``add_material(material)``: a new candidate; every unary gets one more entry and every
  pairwise factor one more row and column (:meth:`QueryFactors.add_candidate`).

After each action :meth:`infer` reports which free parts' top suggestion changed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry.material import Material
from ..geometry.shape import Shape
from .bp import PairwiseBP
from .classes import candidate_classes
from .factor_graph import (
    QueryFactors,
    class_first_choice,
    class_probabilities,
    compute_factors,
    rank_alternatives,
)
from .material_space import material_from_vector, material_vector
from .memex import Database, MaterialMemex, ObjectRecord, database_view
from .shading import class_shading

DAMPING_LADDER = (0.5, 0.75, 0.9)
"""Heavier dampings tried in turn (each for twice ``max_iter`` iterations, warm-started) when
BP has not converged: damping slows the oscillation of a strongly coupled loop until the
convergence test passes."""


@dataclass
class Suggestion:
    candidate: int
    name: str
    probability: float
    vector: list
    material: Material
    similar_objects: bool = False       # one of the most similar database objects uses it
    material_class: str | None = None   # what the material is (from its name), None: unknown
    class_probability: float = 0.0      # the probability of that class (its own without one)

    def to_dict(self) -> dict:
        return {"candidate": self.candidate, "name": self.name, "probability": round(self.probability, 6),
                "class": self.material_class, "class_probability": round(self.class_probability, 6),
                "similar_objects": self.similar_objects,
                "descriptor": [round(float(x), 6) for x in self.vector], "material": self.material.to_gltf()}


class MaterialSession:
    """One query's materials: marginals over the candidates, with user fixations.

    Parameters
    ----------
    factors : QueryFactors of the query
    part_names : (N,) names of the query parts (for messages and lookups)
    damping, max_iter, tol : BP settings
    dtype : BP precision (float32 for interactive speed; float64 for exact checks)
    """

    def __init__(self, factors: QueryFactors, part_names, damping: float = 0.25, max_iter: int = 100,
                 tol: float = 1e-3, dtype=np.float32):
        self.factors = factors
        self.part_names = list(part_names)
        self.damping, self.max_iter, self.tol, self.dtype = damping, max_iter, tol, dtype
        self.fixed: dict[int, int] = {}
        self._potentials = None    # (unary, edges, pairwise) of the whole graph, built on demand
        self._unary = None
        self._bp = None            # PairwiseBP of the full graph (rebuilt when candidates change)
        self._messages = None      # last BP messages, to warm-start the next run
        self._cache: dict = {}     # (candidates, fixations) -> (marginals, BPResult)
        self._classes: list | None = None   # each candidate's material class, for the choice
        self.marginals = np.zeros((factors.n_vars, factors.n_candidates))
        self.last_result = None
        self.infer()

    @classmethod
    def from_record(cls, record: ObjectRecord, db: Database, **kwargs) -> "MaterialSession":
        return cls(compute_factors(record, db), record.part_names, **kwargs)

    # ------------------------------------------------------------------ lookups
    @property
    def n_parts(self) -> int:
        return self.factors.n_vars

    @property
    def candidates(self) -> list:
        return self.factors.candidate_materials

    def candidate_classes(self) -> list:
        """(C,) the material class of each candidate (None: its name says no class)."""
        if self._classes is None or len(self._classes) != self.factors.n_candidates:
            self._classes = candidate_classes(self.candidates)
        return self._classes

    def part_index(self, part) -> int:
        """Index of a part given by index or name (a clear error naming the part otherwise)."""
        if isinstance(part, (int, np.integer)):
            if not 0 <= int(part) < self.n_parts:
                raise KeyError(f"part {part}: the query has parts 0..{self.n_parts - 1}")
            return int(part)
        s = str(part)
        if s in self.part_names:
            return self.part_names.index(s)
        if s.isdigit():
            return self.part_index(int(s))
        close = [n for n in self.part_names if s.lower() in n.lower()][:5]
        hint = f" (did you mean: {', '.join(close)}?)" if close else ""
        raise KeyError(f"part {s!r}: no such part in the query{hint}")

    def candidate_index(self, candidate) -> int:
        """Index of a candidate given by index or material name."""
        if isinstance(candidate, (int, np.integer)) or str(candidate).isdigit():
            c = int(candidate)
            if not 0 <= c < self.factors.n_candidates:
                raise KeyError(f"candidate {c}: there are candidates 0..{self.factors.n_candidates - 1}")
            return c
        names = [m.name for m in self.candidates]
        if candidate in names:
            return names.index(candidate)
        raise KeyError(f"candidate {candidate!r}: no candidate material of that name "
                       f"(some are: {', '.join(names[:8])})")

    # ------------------------------------------------------------------ inference
    def _full_potentials(self):
        if self._potentials is None:
            self._potentials = self.factors.potentials()
        return self._potentials

    def _unary_potential(self) -> np.ndarray:
        if self._unary is None:
            self._unary = self.factors.unary_potential()
        return self._unary

    def reduced_problem(self):
        """The graph over the free parts: (free (M,), unary (M, C), edges (F', 2) local, pairwise (F', C, C))."""
        unary, edges, pair = self._full_potentials()
        n = self.n_parts
        free_mask = np.ones(n, bool)
        for p in self.fixed:
            free_mask[p] = False
        free = np.flatnonzero(free_mask)
        local = -np.ones(n, np.int64)
        local[free] = np.arange(len(free))
        u = unary[free].copy()
        keep = []
        for f, (i, j) in enumerate(edges):
            fi, fj = i in self.fixed, j in self.fixed
            if not fi and not fj:
                keep.append(f)
            elif fi and not fj:
                u[local[j]] *= pair[f][self.fixed[i], :]
            elif fj and not fi:
                u[local[i]] *= pair[f][:, self.fixed[j]]
        keep = np.asarray(keep, np.int64)
        u = u / np.maximum(u.sum(1, keepdims=True), 1e-300)
        u = np.where(np.isfinite(u) & (u.sum(1, keepdims=True) > 0), u, 1.0 / u.shape[1])
        return free, u, local[edges[keep]].reshape(-1, 2), pair[keep]

    def clamped_unary(self) -> np.ndarray:
        """(N, C) unaries with every fixed part's row one-hot at its fixed state.

        BP on the full graph with these unaries runs the same equations as BP on
        :meth:`reduced_problem`: a clamped part's outgoing messages are exactly the rows
        (columns) of its pairwise factors at the fixed state, i.e. the factors reduced to
        unaries of its free neighbours, and nothing flows through it. Running on the full
        graph keeps the prepared factor matrices and lets BP start from the last messages.
        """
        unary = self._unary_potential().copy()
        for p, c in self.fixed.items():
            unary[p] = 0.0
            unary[p, c] = 1.0
        return unary

    def infer(self) -> list[int]:
        """Re-run BP (warm-started from the last messages); returns the parts whose top suggestion changed.

        A state seen before (e.g. after ``unfix`` undoes a ``fix``) returns its stored marginals
        exactly.
        """
        before = self.assignment() if self.marginals.size else None
        key = (self.factors.n_candidates, tuple(sorted(self.fixed.items())))
        if key in self._cache:
            marg, self.last_result = self._cache[key]
            marg = marg.copy()
        else:
            if self._bp is None:
                g = self.factors.graph
                only_similar = g.is_similar & ~g.is_contact   # these all share one potential
                shared = np.maximum(self.factors.similar_potential(), 1e-300) if only_similar.any() else None
                self._bp = PairwiseBP(self.n_parts, g.edges, self.factors.pairwise_potentials(~only_similar),
                                      dtype=self.dtype, shared=shared, is_shared=only_similar)
                self._messages = None
            unary = self.clamped_unary()
            res = self._bp.run(unary, self.max_iter, self.damping, self.tol, init=self._messages, keep_messages=True)
            iterations = res.iterations
            for damping in DAMPING_LADDER:
                if res.converged:
                    break
                if damping <= self.damping:
                    continue
                # light damping is fast after a click but can oscillate on a strongly coupled
                # loop: continue from where it stopped with heavier damping
                res = self._bp.run(unary, 2 * self.max_iter, damping, self.tol, init=res.messages, keep_messages=True)
                iterations += res.iterations
            res = replace(res, iterations=iterations)
            self._messages = res.messages
            C = self.factors.n_candidates
            marg = np.nan_to_num(res.marginals, nan=1.0 / C)
            for p, c in self.fixed.items():
                marg[p] = 0.0
                marg[p, c] = 1.0
            self.last_result = replace(res, messages=None)
            self._cache[key] = (marg.copy(), self.last_result)
        self.marginals = marg
        after = self.assignment()
        if before is None or len(before) != len(after) or before.size == 0:
            return []
        return [int(p) for p in np.flatnonzero(before != after)]

    # ------------------------------------------------------------------ actions
    def fix(self, part, candidate) -> list[int]:
        p, c = self.part_index(part), self.candidate_index(candidate)
        self.fixed[p] = c
        return self.infer()

    def unfix(self, part) -> list[int]:
        self.fixed.pop(self.part_index(part), None)
        return self.infer()

    def add_material(self, material: Material | np.ndarray, name: str | None = None) -> int:
        """Add a new candidate (a Material or an (8,) descriptor); re-infers; returns its index."""
        if isinstance(material, Material):
            vec = material_vector(material)
            mat = material if name is None else replace(material, name=name)
        else:
            vec = np.clip(np.asarray(material, float), 0, 1)
            mat = material_from_vector(vec, name or f"custom_{self.factors.n_candidates}")
        c = self.factors.add_candidate(vec, mat)
        self._potentials = None
        self._unary = None
        self._bp = None
        self._messages = None
        self.marginals = np.concatenate([self.marginals, np.zeros((self.n_parts, 1))], axis=1)
        self.infer()
        return c

    # ------------------------------------------------------------------ results
    def assignment(self) -> np.ndarray:
        """(N,) chosen candidate per part: the fixed one, or the most probable candidate of the
        most probable material class (:func:`~vizcraft.materials.factor_graph.class_first_choice`)."""
        return class_first_choice(self.marginals, self.candidate_classes())

    def ranking(self) -> np.ndarray:
        """(N, C) every part's candidates, best first: its assignment, then the alternatives
        (:func:`~vizcraft.materials.factor_graph.rank_alternatives`)."""
        return rank_alternatives(self.marginals, self.factors.palette, self.factors.palette_weight, self.assignment())

    def suggest(self, part, top: int = 10) -> list[Suggestion]:
        """The part's candidates, best first (:meth:`ranking`), with their marginal probabilities
        and those of their material classes."""
        p = self.part_index(part)
        probs = self.marginals[p]
        classes = self.candidate_classes()
        by_class = self.class_probabilities()[p]
        order = self.ranking()[p, :top]
        palette = self.factors.palette
        return [Suggestion(int(c), self.candidates[c].name, float(probs[c]),
                           self.factors.candidate_vectors[c].tolist(), self.candidates[c],
                           bool(palette is not None and palette[c] > 0), classes[c], float(by_class[c]))
                for c in order]

    def class_probabilities(self) -> np.ndarray:
        """(N, C) the probability of each candidate's material class, per part
        (:func:`~vizcraft.materials.factor_graph.class_probabilities`)."""
        return class_probabilities(self.marginals, self.candidate_classes())

    def assigned_shape(self, shape) -> Shape:
        """A copy of ``shape`` (Shape or ShapeAnalysis, parts in query order) with the assigned materials.

        Glass-class materials are written transparent and light-class ones emissive
        (:func:`~vizcraft.materials.shading.class_shading`).
        """
        choice = self.assignment()
        used = sorted(set(int(c) for c in choice))
        remap = {c: k for k, c in enumerate(used)}
        materials = [class_shading(_finite_material(self.candidates[c])) for c in used]
        parts = [replace(p, material=remap[int(choice[i])]) for i, p in enumerate(shape.parts)]
        for p in parts:
            p.__dict__.pop("face_areas", None)
        return Shape(shape.name, parts, materials, getattr(shape, "source", None), list(getattr(shape, "warnings", [])))

    def summary(self) -> dict:
        res = self.last_result
        return {"parts": self.n_parts, "candidates": self.factors.n_candidates,
                "contact_edges": int(self.factors.graph.is_contact.sum()),
                "similar_shape_edges": int(self.factors.graph.is_similar.sum()),
                "factors": {"unary": self.n_parts, "pairwise": int(len(self.factors.graph.edges))},
                "bp": None if res is None else {"iterations": res.iterations, "converged": bool(res.converged),
                                                "max_change": float(res.max_change)},
                "fixed": {self.part_names[p]: self.candidates[c].name for p, c in self.fixed.items()}}


def _finite_material(m: Material) -> Material:
    """The material with any non-finite number replaced (NaN/Inf never reach an output file)."""
    d = m.to_dict()

    def clean(v):
        if isinstance(v, float):
            return v if np.isfinite(v) else 0.0
        if isinstance(v, list):
            return [clean(x) for x in v]
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    return Material.from_dict(clean(d))


def transfer_materials(memex: MaterialMemex, source: str, records: list, **kwargs) -> list[MaterialSession]:
    """Material transfer (thesis Fig. 6.10): one database object gives a group of queries one look.

    The database is reduced to ``source`` (its parts, contacts and materials are the only
    evidence and its materials the only candidates), with bandwidths from the whole memex.
    Returns one session per query record (their assignments share the source's materials).
    """
    o = memex.object_index(source)
    db = database_view(memex, only=[o])
    return [MaterialSession.from_record(r, db, **kwargs) for r in records]
