"""Contact sheet of held-out models: their own materials beside the memex's leave-one-out assignment.

Usage::

    PYTHONPATH=src python benchmarks/materials_sheet.py --corpus DIR -o sheet.png [--count 8] [--seed 0]

Draws ``count`` held-out objects (:func:`~vizcraft.materials.evaluate.split_of`) with 3 to 40
parts in a seeded random order; for each, the truth (the file's materials) and the full
model's assignment with the object left out of the database, as in ``materials eval``.
Prints one JSON object: the objects and, per object, the class top-1 of the assignment.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vizcraft.corpus import Corpus
from vizcraft.materials.classes import material_class
from vizcraft.materials.evaluate import split_of
from vizcraft.materials.memex import database_view, load_or_build_memex, memex_record
from vizcraft.materials.session import MaterialSession
from vizcraft.render import save_png
from vizcraft.render.sheet import contact_sheet
from vizcraft.render.views import render_shape


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", type=Path, required=True)
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    corpus = Corpus(args.corpus)
    memex, _ = load_or_build_memex(corpus, workers=2)
    counts = np.diff(memex.object_part_offsets)
    pool = [o for o in range(memex.n_objects)
            if split_of(memex.object_names[o]) == "heldout" and 3 <= counts[o] <= 40]
    chosen = np.random.default_rng(args.seed).permutation(pool)[: args.count]
    images, labels, rows = [], [], []
    for o in sorted(int(x) for x in chosen):
        name = memex.object_names[o]
        analysis = corpus.load(name)
        session = MaterialSession.from_record(memex_record(memex, o), database_view(memex, exclude=[o]))
        assigned = session.assigned_shape(analysis)
        images += [render_shape(analysis, width=384, height=384), render_shape(assigned, width=384, height=384)]
        short = name.split("/")[-1]
        labels += [f"{short}: truth", f"{short}: assigned"]
        truth_cls = [material_class(analysis.materials[p.material].name) if p.material is not None else None
                     for p in analysis.parts]
        got_cls = [material_class(session.candidates[c].name) for c in session.assignment()]
        scored = [(t, g) for t, g in zip(truth_cls, got_cls) if t is not None]
        rows.append({"name": name, "parts": int(counts[o]),
                     "class_top1": (sum(t == g for t, g in scored) / len(scored)) if scored else None})
    save_png(args.output, contact_sheet(images, labels, columns=4, title="held-out: truth | leave-one-out assignment"))
    print(json.dumps({"version": 1, "benchmark": "materials_sheet", "output": str(args.output), "objects": rows},
                     indent=2))


if __name__ == "__main__":
    main()
