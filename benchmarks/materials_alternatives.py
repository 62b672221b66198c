"""Benchmark: how the full model ranks the alternatives after its first choice (issue #28), on the dev split.

Prints one JSON object. For every dev-split object (``evaluate.split_of``), left out as in
``vizcraft materials eval``, the full model's marginals are ranked by
``factor_graph.rank_alternatives`` - the first choice the marginal's maximum, the others by
``log marginal + weight * palette``, the palette being the materials of the ``objects`` most
similar objects (``factor_graph.object_palette``) - for a grid of ``objects`` and ``weight``
(weight 0: the marginals alone). Per setting, the mean over objects of top-1 (the same for
every setting) and top-5: the share of an object's parts whose true candidate is ranked first
/ among the first five. The settings ``MemexSettings.palette_objects`` and ``palette_weight``
were chosen from this table; the held-out split was not looked at.

    PYTHONPATH=src .venv/bin/python benchmarks/materials_alternatives.py --corpus DIR
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

OBJECTS = (1, 2, 3, 5)
WEIGHTS = (0.0, 1.0, 2.0, 3.0, 5.0, 8.0)


def sweep(corpus, split: str = "dev") -> dict:
    from tqdm import tqdm

    from vizcraft.corpus.store import CATALOG, is_corpus
    from vizcraft.materials.evaluate import evaluate_object, split_of
    from vizcraft.materials.factor_graph import object_palette, rank_alternatives
    from vizcraft.materials.memex import database_view, load_memex

    if not is_corpus(corpus):
        raise SystemExit(f"{corpus}: not a vizcraft corpus (no {CATALOG}); run `vizcraft analyze FILES --corpus {corpus}`")
    memex = load_memex(corpus)
    if memex is None:
        raise SystemExit(f"{corpus}: no material memex (run `vizcraft materials build --corpus {corpus}`)")
    objects = [o for o in range(len(memex.object_names)) if split_of(memex.object_names[o]) == split]
    hits = {(n, w): [] for n in OBJECTS for w in WEIGHTS}
    t0 = time.perf_counter()
    for o in tqdm(objects, desc=f"{split} objects"):
        seen = {}
        result = evaluate_object(memex, o, simulate_user=False, keep_details=True,
                                 factor_hook=lambda f: seen.setdefault("factors", f))
        if result is None:
            continue
        marginals, truth = result.details["marginals"], result.details["truth"]
        factors = seen["factors"]
        db = database_view(memex, exclude=[o])
        for n in OBJECTS:
            palette = object_palette(memex, factors.similar_objects[:n], db.parts, factors.candidate_vectors)
            for w in WEIGHTS:
                ranking = rank_alternatives(marginals, palette, w)
                hits[n, w].append(((ranking[:, 0] == truth).mean(), (ranking[:, :5] == truth[:, None]).any(1).mean()))
    rows = [{"objects": n, "weight": w, "top1": round(float(np.mean([h[0] for h in v])), 4),
             "top5": round(float(np.mean([h[1] for h in v])), 4)} for (n, w), v in hits.items()]
    return {"split": split, "objects_scored": len(next(iter(hits.values()))), "settings": rows,
            "seconds": round(time.perf_counter() - t0, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--corpus", required=True, help="an analysed corpus with its material memex")
    args = p.parse_args()
    print(json.dumps({"benchmark": "materials_alternatives", **sweep(args.corpus)}, indent=1))


if __name__ == "__main__":
    main()
