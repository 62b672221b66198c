"""The material model's choice per part: the marginal's maximum against the most probable
candidate of the most probable material class (issue #28: "materials of the wrong kind").

Runs the leave-one-out evaluation on one split (the dev split by default: the rule was chosen
there) and, on the same BP marginals and unaries, scores both decisions: exact top-1 (per
object, the share of scored parts whose true candidate is chosen) and class top-1 (per
object, area-weighted over the parts whose true material has a class), each the mean over
objects as ``vizcraft materials eval`` reports them.

Usage::

    PYTHONPATH=src python benchmarks/materials_decision.py --corpus DIR [--split dev]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from tqdm import tqdm

from vizcraft.corpus import Corpus
from vizcraft.materials.evaluate import evaluate_object, split_of
from vizcraft.materials.factor_graph import class_first_choice
from vizcraft.materials.memex import MemexError, load_or_build_memex


def _scores(chosen: np.ndarray, details: dict) -> tuple[float, float | None]:
    """(exact top-1, class top-1 or None) of one object's chosen candidates (N,)."""
    exact = float((chosen == details["truth"]).mean())
    classes, cand_classes = details["classes"], details["candidate_classes"]
    has = np.array([c is not None for c in classes])
    if not has.any():
        return exact, None
    areas = np.where(has, np.asarray(details["areas"], float), 0.0)
    w = areas / areas.sum() if areas.sum() > 0 else has / has.sum()
    hit = np.array([cand_classes[c] == t for c, t in zip(chosen, classes)])
    return exact, float((w * hit).sum())


def decisions(memex, split: str = "dev") -> dict:
    objects = [o for o in range(memex.n_objects) if split == "all" or split_of(memex.object_names[o]) == split]
    rows = {f"{source}, {rule}": ([], []) for source in ("full model's marginals", "unary")
            for rule in ("maximum", "class first")}
    for o in tqdm(objects, desc="leave-one-out", file=sys.stderr):
        r = evaluate_object(memex, o, simulate_user=False, keep_details=True)
        if r is None:
            continue
        d = r.details
        for source, probs in (("full model's marginals", d["marginals"]), ("unary", d["unary"])):
            for rule, chosen in (("maximum", probs.argmax(1)),
                                 ("class first", class_first_choice(probs, d["candidate_classes"]))):
                exact, cls = _scores(chosen, d)
                rows[f"{source}, {rule}"][0].append(exact)
                if cls is not None:
                    rows[f"{source}, {rule}"][1].append(cls)
    return {"split": split, "objects": len(rows["unary, maximum"][0]),
            "top1_percent": {k: round(100 * float(np.mean(v[0])), 2) for k, v in rows.items()},
            "class_top1_percent": {k: round(100 * float(np.mean(v[1])), 2) if v[1] else None
                                   for k, v in rows.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", type=str, required=True, help="an analysed corpus (vizcraft analyze)")
    ap.add_argument("--split", default="dev", choices=("dev", "heldout", "all"))
    args = ap.parse_args()
    try:
        memex, _ = load_or_build_memex(Corpus(args.corpus), workers=2)
    except (FileNotFoundError, MemexError) as exc:
        raise SystemExit(f"materials_decision: {exc}") from None
    print(json.dumps({"benchmark": "materials_decision", **decisions(memex, args.split)}, indent=2))


if __name__ == "__main__":
    main()
