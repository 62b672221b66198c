"""Material memex benchmarks; prints one JSON object.

Usage::

    PYTHONPATH=src python benchmarks/materials.py [--corpus DIR] [--skip-build]
    PYTHONPATH=src python benchmarks/materials.py --descriptors-against REV [--corpus DIR] [--repeats 7]
    PYTHONPATH=src python benchmarks/materials.py --session-against REV [--corpus DIR] [--repeats 7]

* ``bp_50_iterations``: exactly 50 iterations (no early stop) of loopy BP on a graph of 211
  unary and 623 pairwise factors with 50 candidates (thesis: 4,897 ms CPU, 158 ms GPU; goal
  <= 50 ms). The graph is procedural: 211 random points in a box, each joined to its nearest
  neighbours until there are 623 edges (loopy, like a contact + similar-shape graph), random
  positive potentials.
* ``factors``: computing every potential for the largest real query (the shared corpus's
  239-part Kenney/Quaternius model closest to 250 parts, left out of the database) against
  the database (goal <= 300 ms); the query's descriptors are timed separately (the first
  call, and the median of five more);
  ``retrieval_terms_ab``: the same with and without the unary's retrieval terms (issue #28),
  interleaved, so both see the same load.
* ``fixation``: one fixation (fix a part, rebuild the reduced graph, BP to convergence) on
  that query (goal <= 100 ms).
* ``--descriptors-against REV``: only the 239-part query's descriptors, with today's
  ``materials.descriptors`` and with the one at git ``REV`` in turns in one process (other
  jobs' load falls on both alike): median ms of each, their ratio, the largest difference.
* ``--session-against REV``: only opening a session on that query (its potentials and the
  first BP run) with today's ``materials.session`` and factors and with those of ``REV`` in
  turns: median ms of each, their ratio, whether the marginals are equal.
* ``precompute``: building the memex of the whole database corpus from its analyses
  (descriptors, neighbour tables, graph; thesis: 10 h for 276 shapes; goal <= 10 min for 300).

The default corpus is the 216 shared models plus 90 procedural shapes (10 per category,
seed 100), analysed into ``/tmp/vizcraft_materials_bench`` if absent: 306 objects.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from revisions import module_at  # the sibling scripts: benchmarks/ is on sys.path

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "models"


def bp_benchmark(repeats: int = 7, seed: int = 0) -> dict:
    from scipy.spatial import cKDTree

    from vizcraft.materials.bp import PairwiseBP

    rng = np.random.default_rng(seed)
    n, f_target, c = 211, 623, 50
    pts = rng.random((n, 3))
    tree = cKDTree(pts)
    edges: set = set()
    k = 2
    while len(edges) < f_target:
        _, idx = tree.query(pts, k + 1)
        for i in range(n):
            for j in idx[i, 1:]:
                if len(edges) < f_target:
                    edges.add((min(i, int(j)), max(i, int(j))))
        k += 1
    e = np.array(sorted(edges))
    unary = rng.random((n, c)) + 1e-3
    pair = np.exp(rng.standard_normal((len(e), c, c)))
    out = {"graph": "procedural random geometric graph", "unary_factors": n, "pairwise_factors": int(len(e)),
           "candidates": c, "iterations": 50}
    for name, dtype in (("float32", np.float32), ("float64", np.float64)):
        bp = PairwiseBP(n, e, pair, dtype=dtype)
        bp.run(unary, max_iter=3, fixed_iterations=True)  # warm-up
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            res = bp.run(unary, max_iter=50, fixed_iterations=True)
            times.append(time.perf_counter() - t)
            assert res.iterations == 50
        out[f"{name}_ms_median"] = round(1000 * float(np.median(times)), 2)
        out[f"{name}_ms_min"] = round(1000 * float(np.min(times)), 2)
    out["goal_ms"] = 50
    out["thesis_ms"] = {"cpu": 4897, "gpu_gtx275": 158}
    return out


def ensure_corpus(root: Path) -> Path:
    from vizcraft.corpus import Corpus, analyze_paths
    from vizcraft.synthetic import generate_corpus

    if (root / "catalog.sqlite").is_file() and len(Corpus(root)) >= 300:
        return root
    models = root.parent / (root.name + "_procedural")
    generate_corpus(models / "procedural", per_category=10, seed=100)
    analyze_paths([SHARED, models], root, workers=min(2, os.cpu_count() or 1))
    return root


def largest_query(corpus, memex):
    """(index in the memex, analysis) of the object whose part count is closest to 250."""
    counts = np.diff(memex.object_part_offsets)
    o = int(np.argmin(np.abs(counts - 250)))
    return o, corpus.load(memex.object_names[o])


def descriptors_against(corpus_dir: Path, revision: str, repeats: int) -> dict:
    """``--descriptors-against REV``: the largest query's part and object descriptors by today's
    module and by the one at ``revision``, in turns (the first round a warm-up)."""
    from vizcraft.corpus import Corpus
    from vizcraft.materials import descriptors as today
    from vizcraft.materials.memex import load_or_build_memex

    corpus = Corpus(corpus_dir)
    memex, _ = load_or_build_memex(corpus, workers=2)
    _, analysis = largest_query(corpus, memex)
    modules = {"today": today, revision: module_at(revision, "vizcraft.materials.descriptors")}
    times: dict[str, list[float]] = {k: [] for k in modules}
    results = {}
    for rep in range(repeats + 1):
        for label, module in modules.items():
            t = time.perf_counter()
            results[label] = module.analysis_descriptors(analysis)
            if rep:
                times[label].append(time.perf_counter() - t)
    med = {k: 1000 * float(np.median(v)) for k, v in times.items()}
    (p_new, o_new), (p_old, o_old) = results["today"], results[revision]
    return {"query": analysis.name, "parts": len(analysis.parts),
            "triangles": int(sum(len(p.faces) for p in analysis.parts)), "against": revision,
            **{f"{k}_ms": round(v, 1) for k, v in med.items()}, "ratio": round(med[revision] / med["today"], 2),
            "largest_difference": float(max(np.abs(p_new - p_old).max(), np.abs(o_new - o_old).max())),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def session_against(corpus_dir: Path, revision: str, repeats: int) -> dict:
    """``--session-against REV``: a :class:`MaterialSession` opened on the largest query's
    factors by today's module and by the one at ``revision``, in turns (the first round a
    warm-up)."""
    from vizcraft.corpus import Corpus
    from vizcraft.materials import session as today
    from vizcraft.materials.factor_graph import compute_factors
    from vizcraft.materials.memex import database_view, describe_analysis, load_or_build_memex

    corpus = Corpus(corpus_dir)
    memex, _ = load_or_build_memex(corpus, workers=2)
    o, analysis = largest_query(corpus, memex)
    record = describe_analysis(analysis)
    db = database_view(memex, exclude=[o])
    factors = compute_factors(record, db)
    # the session at REV over the factors of REV's factor graph (their potentials are its)
    old_factors = module_at(revision, "vizcraft.materials.factor_graph").compute_factors(record, db)
    modules = {"today": (today, factors), revision: (module_at(revision, "vizcraft.materials.session"), old_factors)}
    times: dict[str, list[float]] = {k: [] for k in modules}
    marginals = {}
    for rep in range(repeats + 1):
        for label, (module, query_factors) in modules.items():
            t = time.perf_counter()
            marginals[label] = module.MaterialSession(query_factors, record.part_names).marginals
            if rep:
                times[label].append(time.perf_counter() - t)
    med = {k: 1000 * float(np.median(v)) for k, v in times.items()}
    return {"query": analysis.name, "parts": len(record.part_names), "candidates": factors.n_candidates,
            "pairwise_factors": int(len(factors.graph.edges)), "against": revision,
            **{f"{k}_ms": round(v, 1) for k, v in med.items()}, "ratio": round(med[revision] / med["today"], 2),
            "same_marginals": bool(np.array_equal(marginals["today"], marginals[revision])),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def query_benchmarks(corpus_dir: Path, skip_build: bool, repeats: int = 5) -> dict:
    from vizcraft.corpus import Corpus
    from vizcraft.materials.factor_graph import compute_factors
    from vizcraft.materials.memex import build_memex, database_view, describe_analysis, load_or_build_memex
    from vizcraft.materials.session import MaterialSession

    corpus = Corpus(corpus_dir)
    out: dict = {}
    if not skip_build:
        t = time.perf_counter()
        memex = build_memex(corpus, workers=2)
        out["precompute"] = {"objects": memex.n_objects, "parts": memex.n_parts, "workers": 2,
                             "seconds": round(time.perf_counter() - t, 2), "breakdown": memex.timings,
                             "goal_s": 600, "thesis_s": 36000, "thesis_objects": 276,
                             "database": "216 shared models + 90 procedural shapes"}
    memex, _ = load_or_build_memex(corpus, workers=2)
    o, analysis = largest_query(corpus, memex)
    name = analysis.name
    desc_times = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        record = describe_analysis(analysis)
        desc_times.append(time.perf_counter() - t)
    db = database_view(memex, exclude=[o])
    compute_factors(record, db)  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        factors = compute_factors(record, db)
        times.append(time.perf_counter() - t)
    out["factors"] = {"query": name, "query_parts": len(record.part_names), "database_objects": int(len(db.objects)),
                      "database_parts": int(len(db.parts)), "candidates": factors.n_candidates,
                      "pairwise_factors": int(len(factors.graph.edges)),
                      "contact_factors": int(factors.graph.is_contact.sum()),
                      "similar_shape_factors": int(factors.graph.is_similar.sum()),
                      "ms_median": round(1000 * float(np.median(times)), 1), "ms_min": round(1000 * min(times), 1),
                      "query_descriptor_ms_first": round(1000 * desc_times[0], 1),
                      "query_descriptor_ms_median": round(1000 * float(np.median(desc_times[1:])), 1),
                      "goal_ms": 300, "thesis_ms": [500, 3000]}
    # what the unary's retrieval terms (issue #28) cost: with and without them, interleaved in
    # this process so that both see the same machine load
    model = memex.settings
    without = replace(model, retrieval_weight=0.0, object_copy_weight=0.0)
    with_t, without_t = [], []
    for _ in range(repeats):
        for target, settings in ((with_t, model), (without_t, without)):
            memex.settings = settings     # the database view reads the memex's settings
            t = time.perf_counter()
            compute_factors(record, db)
            target.append(time.perf_counter() - t)
    memex.settings = model
    out["factors"]["retrieval_terms_ab"] = {"with_ms_median": round(1000 * float(np.median(with_t)), 1),
                                            "without_ms_median": round(1000 * float(np.median(without_t)), 1)}
    t = time.perf_counter()
    session = MaterialSession(factors, record.part_names)   # potentials + first BP run
    t_first = time.perf_counter() - t
    first_iterations = session.last_result.iterations
    rng = np.random.default_rng(0)
    fix_times, iters = [], []
    for p in rng.choice(session.n_parts, repeats, replace=False):
        alt = int(np.argsort(-session.marginals[p])[1])
        t = time.perf_counter()
        session.fix(int(p), alt)
        fix_times.append(time.perf_counter() - t)
        iters.append(session.last_result.iterations)
        session.fixed.clear()
        session.infer()
    out["fixation"] = {"query_parts": session.n_parts, "candidates": session.factors.n_candidates,
                       "first_inference_ms": round(1000 * t_first, 1), "first_bp_iterations": first_iterations,
                       "ms_median": round(1000 * float(np.median(fix_times)), 1),
                       "ms_max": round(1000 * max(fix_times), 1), "bp_iterations": iters, "goal_ms": 100}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", type=Path, default=Path("/tmp/vizcraft_materials_bench"))
    ap.add_argument("--skip-build", action="store_true", help="Reuse the stored memex (no precompute timing).")
    ap.add_argument("--descriptors-against", metavar="REV",
                    help="only the query's descriptors, today's and those at git REV in turns, and their ratio")
    ap.add_argument("--session-against", metavar="REV",
                    help="only opening a session on the query, today's session module and the one at git REV in "
                         "turns, and their ratio")
    ap.add_argument("--repeats", type=int, default=7, help="rounds of --descriptors-against / --session-against")
    args = ap.parse_args()
    if args.descriptors_against:
        print(json.dumps({"benchmark": "materials --descriptors-against", "descriptors": descriptors_against(
            ensure_corpus(args.corpus), args.descriptors_against, args.repeats)}, indent=2))
        return
    if args.session_against:
        print(json.dumps({"benchmark": "materials --session-against", "session": session_against(
            ensure_corpus(args.corpus), args.session_against, args.repeats)}, indent=2))
        return
    import torch

    result = {"version": 1, "benchmark": "materials", "machine": {"cpus": os.cpu_count(), "torch_threads":
                                                                   torch.get_num_threads(),
                                                                   "python": platform.python_version()}}
    result["bp_50_iterations"] = bp_benchmark()
    if SHARED.is_dir() or (args.corpus / "catalog.sqlite").is_file():
        corpus = ensure_corpus(args.corpus)
        result.update(query_benchmarks(corpus, args.skip_build))
    else:
        result["note"] = f"shared models not found at {SHARED}: only the BP benchmark ran"
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
