"""Why the full material model loses exact top-1 to 1-NN and top-5 to copying a similar object (issue #28).

Runs the leave-one-out evaluation on one split (the dev split by default: the model is never
tuned on the held-out objects) and, pooling the scored parts of every object, counts:

* ``top1``: parts where 1-NN (``nearest_part``) is right and the full model wrong, and the
  reverse; for the first group, the rank of the true candidate in the unary and in the full
  marginals, whether the unary alone had it first (then the pairwise terms moved it away),
  and the unary's probability of its first choice and of the truth;
* ``top5``: parts where ``similar_object`` has the truth in its first five and the full model
  not, and the reverse, with the truth's rank in the full model;
* ``sharpness``: over all scored parts, the median probability of the unary's first choice
  and its effective number of candidates (``exp`` of the entropy);
* ``top1_by_nearest_distance``: the scored parts in tenths by the L1 distance to their
  nearest database part, and in each the share that 1-NN, the full model and the unary get
  right (pooled over parts, not averaged over objects as ``materials eval`` does).

Usage::

    PYTHONPATH=src python benchmarks/materials_diagnose.py --corpus DIR [--split dev] [--set KEY=VALUE ...]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from vizcraft.corpus import Corpus
from vizcraft.materials.evaluate import evaluate_object, split_of
from vizcraft.materials.memex import MemexSettings, load_or_build_memex


def _rank_of(ranking: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,) 1-based rank of each part's true candidate in its (N, C) ranking."""
    return np.argmax(ranking == truth[:, None], axis=1) + 1


def _rank_histogram(ranks: np.ndarray) -> dict:
    n = max(len(ranks), 1)
    return {"1": round(float((ranks == 1).sum() / n), 3), "2-5": round(float(((ranks >= 2) & (ranks <= 5)).sum() / n), 3),
            "6-20": round(float(((ranks >= 6) & (ranks <= 20)).sum() / n), 3), ">20": round(float((ranks > 20).sum() / n), 3),
            "median": float(np.median(ranks)) if len(ranks) else None}


def diagnose(memex, split: str = "dev") -> dict:
    objects = [o for o in range(memex.n_objects) if split == "all" or split_of(memex.object_names[o]) == split]
    rows = []
    for o in tqdm(objects, desc="diagnose", file=sys.stderr):
        r = evaluate_object(memex, o, simulate_user=False, keep_details=True)
        if r is not None:
            rows.append(r.details)
    cat = {k: np.concatenate([d[k] for d in rows]) for k in ("truth", "unary", "marginals")}
    rk = {m: np.concatenate([d["rankings"][m] for d in rows]) for m in ("full", "unary_only", "nearest_part",
                                                                          "similar_object")}
    truth = cat["truth"]
    rank = {m: _rank_of(rk[m], truth) for m in rk}
    n = len(truth)
    nn_only = (rank["nearest_part"] == 1) & (rank["full"] > 1)
    full_only = (rank["full"] == 1) & (rank["nearest_part"] > 1)
    unary, marg = cat["unary"], cat["marginals"]
    rows_n = np.arange(n)
    top1 = {
        "parts": n,
        "nearest_part_right": int((rank["nearest_part"] == 1).sum()), "full_right": int((rank["full"] == 1).sum()),
        "unary_right": int((rank["unary_only"] == 1).sum()),
        "nearest_right_full_wrong": int(nn_only.sum()), "full_right_nearest_wrong": int(full_only.sum()),
        "there_unary_rank_of_truth": _rank_histogram(rank["unary_only"][nn_only]),
        "there_full_rank_of_truth": _rank_histogram(rank["full"][nn_only]),
        "there_unary_had_it_first": int((rank["unary_only"][nn_only] == 1).sum()),
        "there_unary_p_first_median": round(float(np.median(unary[nn_only].max(1))), 3) if nn_only.any() else None,
        "there_unary_p_truth_median": round(float(np.median(unary[rows_n, truth][nn_only])), 3) if nn_only.any() else None,
        "there_full_p_first_median": round(float(np.median(marg[nn_only].max(1))), 3) if nn_only.any() else None,
        "unary_right_full_wrong": int(((rank["unary_only"] == 1) & (rank["full"] > 1)).sum()),
        "full_right_unary_wrong": int(((rank["full"] == 1) & (rank["unary_only"] > 1)).sum()),
    }
    so5, f5 = rank["similar_object"] <= 5, rank["full"] <= 5
    top5 = {"similar_object_in5": int(so5.sum()), "full_in5": int(f5.sum()),
            "similar_in5_full_not": int((so5 & ~f5).sum()), "full_in5_similar_not": int((f5 & ~so5).sum()),
            "there_full_rank_of_truth": _rank_histogram(rank["full"][so5 & ~f5]),
            "there_unary_rank_of_truth": _rank_histogram(rank["unary_only"][so5 & ~f5])}
    p = np.clip(unary, 1e-300, 1.0)
    entropy = -(p * np.log(p)).sum(1)
    sharp = {"unary_p_first_median": round(float(np.median(unary.max(1))), 3),
             "unary_effective_candidates_median": round(float(np.median(np.exp(entropy))), 2),
             "full_p_first_median": round(float(np.median(marg.max(1))), 3)}
    # where 1-NN wins: by how near the part's nearest database part is (tenths of the parts)
    near = np.concatenate([d["nearest_distance"] for d in rows])
    edges = np.quantile(near, np.linspace(0, 1, 11))
    tenth = np.clip(np.searchsorted(edges, near, side="right") - 1, 0, 9)
    by_distance = [{"nearest_distance": [round(float(edges[k]), 2), round(float(edges[k + 1]), 2)],
                    "parts": int((tenth == k).sum()),
                    "nearest_part_right": round(float((rank["nearest_part"][tenth == k] == 1).mean()), 3),
                    "full_right": round(float((rank["full"][tenth == k] == 1).mean()), 3),
                    "unary_right": round(float((rank["unary_only"][tenth == k] == 1).mean()), 3)}
                   for k in range(10) if (tenth == k).any()]
    return {"split": split, "objects": len(rows), "top1": top1, "top5": top5, "sharpness": sharp,
            "top1_by_nearest_distance": by_distance,
            "settings": memex.settings.to_dict()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--split", default="dev", choices=("dev", "heldout", "all"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a query-time MemexSettings field for this run")
    a = ap.parse_args()
    memex, _ = load_or_build_memex(Corpus(a.corpus), workers=1)
    changes = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        default = getattr(MemexSettings(), k)
        changes[k] = type(default)(v) if not isinstance(default, bool) else v.lower() in ("1", "true", "yes")
    if changes:
        memex.settings = replace(memex.settings, **changes)
    print(json.dumps(diagnose(memex, a.split), indent=1))


if __name__ == "__main__":
    main()
