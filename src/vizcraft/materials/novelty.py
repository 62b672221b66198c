"""How unlike the material database a query object is.

The model's bandwidths are relative (sigma_s from the query's 5th nearest object, sigma_p from
each part's own distances), so the factors look the same for a query with close relatives in
the database and for one with none: a power tool against a furniture library still gets
confident materials, borrowed from its least-unlike objects. This module says when that is
the case, so that the result is reported as a guess rather than silently written.

The measure: the query's nearest database object (L1 distance between object descriptors)
against the database objects' own nearest distances (each to its nearest other database
object). Its percentile there is how many database objects have a nearer relative than the
query has; at or above :data:`NOVEL_PERCENTILE` the query is *novel*.

    >>> n = Novelty(nearest="chair_7", distance=64.0, percentile=97.0, database_median=30.0)
    >>> n.novel
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .similarity import l1_distances

NOVEL_PERCENTILE = 90.0
"""A query whose nearest database object is farther than this share (%) of the database
objects' own nearest is novel. Chosen on the dev split of the shared models
(``benchmarks/materials_eval_table.py eval.json --novelty``): the 10 of 67 objects at or above
90 got 17.7 % of their parts' classes right, the other 57 44.7 %; at 95 the 5 above got 27.5 %."""


@dataclass(frozen=True)
class Novelty:
    """nearest: the nearest database object's name; distance: its L1 object-descriptor
    distance; percentile: % of database objects whose own nearest is nearer than that;
    database_median: the median of those own nearest distances."""

    nearest: str
    distance: float
    percentile: float
    database_median: float

    @property
    def novel(self) -> bool:
        return self.percentile >= NOVEL_PERCENTILE

    def note(self, query: str) -> str:
        """The warning shown with a novel query's result."""
        return (f"{query}: unlike every object in the material database: its nearest ({self.nearest}, distance "
                f"{self.distance:.0f}) is farther than {self.percentile:.0f} % of the database's objects are from "
                f"their own nearest (median {self.database_median:.0f}), so the materials are borrowed from "
                "dissimilar objects and are guesses; a corpus with similar models (--corpus) gives better ones")

    def to_dict(self) -> dict:
        return {"nearest": self.nearest, "distance": round(self.distance, 2), "percentile": round(self.percentile, 1),
                "database_median": round(self.database_median, 2), "novel": self.novel}


def object_novelty(memex, descriptor: np.ndarray, objects: np.ndarray | None = None) -> Novelty | None:
    """How novel a query with object ``descriptor`` (D,) is against the memex's ``objects``
    (active object indices, default all): None for a database of fewer than two objects.
    """
    objects = np.arange(memex.n_objects) if objects is None else np.asarray(objects, np.int64)
    if len(objects) < 2:
        return None
    d = l1_distances(np.asarray(descriptor, np.float64)[None], memex.object_descriptors[objects])[0]
    among = memex.object_distances[np.ix_(objects, objects)]
    own = np.where(np.eye(len(objects), dtype=bool), np.inf, among).min(1)
    k = int(np.argmin(d))
    return Novelty(nearest=memex.object_names[int(objects[k])], distance=float(d[k]),
                   percentile=float(100.0 * np.mean(own < d[k])), database_median=float(np.median(own)))
