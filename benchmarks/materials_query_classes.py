"""What material classes one query gets, and how unlike the database it is (issue #28's saw check).

Assigns QUERY against the built-in material library (what ``vizcraft materials assign``
uses without ``--corpus``) or a corpus, with the model as it is and with the retrieval terms
of the unary switched off (the model before issue #28's fix), and prints per setting the
area fractions of the assigned classes and materials, the five most similar database objects
with their object-descriptor distances, and where the nearest one's distance falls among the
database objects' own nearest-object distances (how novel the query is).

Usage::

    PYTHONPATH=src python benchmarks/materials_query_classes.py QUERY [--corpus DIR]

e.g. ``../shared/data/models/khronos_gltf_sample_models/ReciprocatingSaw.glb``. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from vizcraft.corpus import Corpus
from vizcraft.materials.classes import material_class
from vizcraft.materials.memex import builtin_memex, load_or_build_memex
from vizcraft.materials.query import open_query, query_session
from vizcraft.materials.similarity import l1_distances

SETTINGS = {"model": {}, "without retrieval terms": {"retrieval_weight": 0.0, "object_copy_weight": 0.0}}


def _fractions(names, areas) -> dict:
    c = Counter()
    for n, a in zip(names, areas):
        c[str(n)] += float(a)
    total = sum(c.values()) or 1.0
    return {k: round(v / total, 3) for k, v in c.most_common(8)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("query")
    ap.add_argument("--corpus", type=Path, default=None)
    a = ap.parse_args()
    memex = load_or_build_memex(Corpus(a.corpus), workers=1)[0] if a.corpus else builtin_memex()
    q = open_query(a.query, a.corpus, memex)
    areas = np.asarray(q.record.part_areas, float)
    d_db = l1_distances(memex.object_descriptors, memex.object_descriptors)
    np.fill_diagonal(d_db, np.inf)
    own_nearest = d_db.min(1)
    d_q = l1_distances(q.record.object_descriptor[None], memex.object_descriptors)[0]
    if q.own is not None:
        d_q[q.own] = np.inf
    order = np.argsort(d_q)[:5]
    out = {"query": a.query, "database": str(a.corpus) if a.corpus else "built-in", "parts": len(areas),
           "similar_objects": [{"name": memex.object_names[o], "distance": round(float(d_q[o]), 1)} for o in order],
           "nearest_distance_percentile_among_database_objects":
               round(float((own_nearest < d_q[order[0]]).mean() * 100), 1),
           "database_nearest_object_distance": {"median": round(float(np.median(own_nearest)), 1),
                                                "p90": round(float(np.percentile(own_nearest, 90)), 1)}}
    base = memex.settings
    for label, change in SETTINGS.items():
        memex.settings = replace(base, **change)
        session = query_session(q, memex)
        chosen = [session.candidates[c].name for c in session.assignment()]
        out[label] = {"classes": _fractions([material_class(n) for n in chosen], areas),
                      "materials": _fractions(chosen, areas)}
    memex.settings = base
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
