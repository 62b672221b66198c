"""The built-in demo (``make demo``): procedural corpus -> analysis -> contact sheets."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .corpus import Corpus, analyze_paths
from .fixtures import generate_corpus
from .render import contact_sheet, save_png
from .render.views import render_shape


def run_demo(output, progress: Callable[[int, int, str], None] | None = None, per_category: int = 2,
             seed: int = 0, cell: int = 256) -> dict:
    """Generate the procedural corpus, analyse it, and write contact sheets.

    Writes under ``output``: ``models/`` (GLB files with ``.truth.json`` sidecars),
    ``corpus/`` (the analysed corpus) and ``hierarchy_levels.png`` (each shape with its
    materials, then coloured by its level-1, level-2 and finest nodes). Returns the paths
    and counts.
    """
    output = Path(output)
    models = output / "models"
    corpus_dir = output / "corpus"
    if progress:
        progress(0, 1, "generating procedural shapes")
    generate_corpus(models, per_category=per_category, seed=seed)
    report = analyze_paths([models], corpus_dir, progress=(lambda d, t, n: progress(d, t, f"analysing {n}"))
                           if progress else None)
    corpus = Corpus(corpus_dir)
    names = corpus.names()
    images, labels = [], []
    for i, name in enumerate(names):
        a = corpus.load(name)
        depth = a.hierarchy.depth
        images.append(render_shape(a, color_by="material", width=cell, height=cell))
        labels.append(f"{name} ({a.symmetry.kind})")
        # level 1, level 2 and the finest level; blank tiles where the hierarchy is shallower
        shown = sorted({min(1, depth - 1), min(2, depth - 1), depth - 1})
        for k in shown:
            n = len(a.hierarchy.levels[k])
            images.append(render_shape(a, color_by=f"level:{k}", width=cell, height=cell))
            labels.append(f"level {k}/{depth - 1}: {n} node{'s' if n != 1 else ''}")
        for _ in range(3 - len(shown)):
            images.append(np.full((cell, cell, 3), 255, np.uint8))
            labels.append("")
        if progress:
            progress(i + 1, len(names), f"rendering {name}")
    sheet = contact_sheet(images, labels, columns=8,
                          title="vizcraft demo: materials, then hierarchy levels (colour = node)")
    levels_png = save_png(output / "hierarchy_levels.png", sheet)
    return {
        "analysed": len(report.analysed),
        "unchanged": len(report.skipped),
        "failed": report.failed,
        "shapes": names,
        "outputs": {"models": str(models), "corpus": str(corpus_dir), "hierarchy_levels": str(levels_png)},
    }
