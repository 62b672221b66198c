"""The built-in demo (``make demo``): procedural corpus -> analysis -> contact sheets."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .corpus import Corpus, analyze_paths
from .fixtures import generate_corpus
from .render import contact_sheet, save_png
from .render.views import render_shape


def run_demo(output, progress: Callable[[int, int, str], None] | None = None, per_category: int = 2,
             seed: int = 0, cell: int = 320) -> dict:
    """Generate the procedural corpus, analyse it, and write contact sheets.

    Writes under ``output``: ``models/`` (GLB files), ``corpus/`` (the analysed corpus),
    ``hierarchy_levels.png`` (each shape coloured by its level-1, level-2 and finest nodes)
    and ``materials.png`` (each shape with its materials). Returns the paths and counts.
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
    level_images, level_labels, material_images = [], [], []
    for i, name in enumerate(names):
        a = corpus.load(name)
        depth = a.hierarchy.depth
        shown = sorted({min(1, depth - 1), min(2, depth - 1), depth - 1})
        for k in shown:
            level_images.append(render_shape(a, color_by=f"level:{k}", width=cell, height=cell))
            level_labels.append(f"{name} L{k}/{depth - 1} ({len(a.hierarchy.levels[k])} nodes)")
        material_images.append(render_shape(a, color_by="material", width=cell, height=cell))
        if progress:
            progress(i + 1, len(names), f"rendering {name}")
    levels_png = save_png(output / "hierarchy_levels.png",
                          contact_sheet(level_images, level_labels, columns=3,
                                        title="vizcraft demo: hierarchy levels (colour = node)"))
    materials_png = save_png(output / "materials.png",
                             contact_sheet(material_images, names, columns=4, title="vizcraft demo: materials"))
    return {
        "analysed": len(report.analysed),
        "unchanged": len(report.skipped),
        "failed": report.failed,
        "shapes": names,
        "outputs": {"models": str(models), "corpus": str(corpus_dir), "hierarchy_levels": str(levels_png),
                    "materials": str(materials_png)},
    }
